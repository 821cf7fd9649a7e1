"""`python -m soc_jax.plot`: curves of one's own runs, labelled by how their configs differ."""

from __future__ import annotations

import json
import shutil

from soc_jax import plot
from soc_jax.config_checks import SECTION_FIELD


def test_two_runs_are_drawn_and_labelled_by_the_key_that_differs(soc_bandit_run, tmp_path, capsys):
    # A second run that differs in one key: the bandit run with another option_epsilon.
    other = tmp_path / "other"
    shutil.copytree(soc_bandit_run, other, ignore=shutil.ignore_patterns("checkpoints", "tb"))
    cfg = json.loads((other / "config.json").read_text())
    section = {**cfg[SECTION_FIELD], "option_epsilon": 0.1}
    (other / "config.json").write_text(json.dumps({**cfg, SECTION_FIELD: section, "seed": 5}))
    out = tmp_path / "figures" / "curves.png"
    assert plot.main([str(soc_bandit_run), str(other), f"out={out}"]) == 0
    assert out.read_bytes().startswith(b"\x89PNG")
    assert not list(out.parent.glob("*.tmp"))  # written atomically: no temporary left
    printed = capsys.readouterr().out
    assert "seed=0, option_epsilon=0.0 (2 seeds)" in printed
    assert "seed=5, option_epsilon=0.1 (2 seeds)" in printed


def test_the_curves_exist_in_a_real_run(soc_bandit_run):
    from soc_jax import metrics

    for metric, _ in plot.PANELS:
        steps, values = metrics.read_eval_curves(soc_bandit_run / metrics.METRICS_FILE, metric)
        assert steps == [200, 400, 600] and len(values) == 2


def test_default_output_is_in_the_first_run(soc_bandit_run, capsys):
    assert plot.main([str(soc_bandit_run)]) == 0
    assert (soc_bandit_run / plot.PLOT_FILE).is_file()
    assert "bandit (2 seeds)" in capsys.readouterr().out


def test_bad_arguments_name_themselves(tmp_path, capsys):
    assert plot.main([str(tmp_path)]) == 2
    assert f"{tmp_path}: not a run directory" in capsys.readouterr().err
    assert plot.main(["size=3"]) == 2
    assert "bad argument 'size=3'" in capsys.readouterr().err
    assert plot.main([]) == 2
    assert "expected at least one run directory" in capsys.readouterr().err
