"""experiments/ablate_option_keys.py: the rows are the lasting set less one group each, and the
table and drop rule on run directories written by hand."""

import json
import math
import pathlib

import experiment_scripts
import pytest

from soc_jax import config
from soc_jax.algos.soc import config as soc_config

ablate = experiment_scripts.load("ablate_option_keys")


def test_each_row_sets_its_group_back_to_the_papers_values_and_nothing_else():
    lasting, paper = soc_config.OPTION_DEFAULTS["lasting"], soc_config.OPTION_DEFAULTS["paper"]
    seen: set[str] = set()
    for row, (_, overrides) in ablate.GROUPS.items():
        cfg, _ = config.parse_overrides(ablate.train_argv("hopper", row, pathlib.Path("r"))[:-1])
        for key in lasting:
            expected = overrides.get(key, lasting[key])
            assert getattr(cfg.algo_section, key) == expected, (row, key)
            if key in overrides:
                assert overrides[key] == paper[key], (row, key)
        # no-e names termination_advantage too: group (a)'s key, which is raw without a bias.
        own = set(overrides) - ({"termination_advantage"} if row == "no-e" else set())
        assert not own & seen, row
        seen |= own
    # The groups cover the lasting keys once each.
    assert seen == set(lasting)


def _run_dir(root, name, returns, duration, usage, steps=(80_000, 90_000, 100_000)):
    """A finished run: an eval line per step (returns[i] per seed) and the final option
    figures."""
    run_dir = root / name
    run_dir.mkdir(parents=True)
    lines = [{"kind": "train", "step": 20_000, "perf/env_steps_per_s": 50.0}]
    for i, step in enumerate(steps):
        lines.append(
            {
                "kind": "eval",
                "step": step,
                "eval/episode_return": returns[i],
                "eval/option_duration": duration,
                "eval/option_usage_min": usage,
            }
        )
    (run_dir / "metrics.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    (run_dir / "config.json").write_text(json.dumps({"learning_starts": 10_000}))
    return run_dir


def test_table_verdicts_by_hand(tmp_path):
    flat = [[100.0, 200.0, 300.0]] * 3  # last-three means per seed: 100, 200, 300
    for env in ablate.ENVS:
        _run_dir(tmp_path, f"{env}-full", flat, [20.0, 12.0, 15.0], [0.2, 0.15, 0.1])
        # Same return: kept options, but walker2d's last a median of 9 steps.
        duration = [9.0, 8.0, 30.0] if env == "walker2d" else [11.0, 12.0, 13.0]
        _run_dir(tmp_path, f"{env}-no-a", flat, duration, [0.2, 0.2, 0.2])
        # Every seed 150 lower: t = -150 / sqrt(2 * 10000 / 3) = -1.84 < -1.
        _run_dir(tmp_path, f"{env}-no-c", flat, [20.0, 20.0, 20.0], [0.12, 0.11, 0.1])
    lower = [[-50.0, 50.0, 150.0]] * 3
    _run_dir(tmp_path, "hopper-no-e", lower, [20.0, 20.0, 20.0], [0.2, 0.2, 0.2])
    # A row stopped part-way (no evaluation at 100k) is left out.
    _run_dir(tmp_path, "walker2d-no-e", flat, [20.0] * 3, [0.2] * 3, steps=(6e4, 7e4, 8e4))
    out = tmp_path / "ablation.json"
    result = ablate.table(tmp_path, out, flops=False)
    assert json.loads(out.read_text()) == result
    hopper = result["envs"]["hopper"]
    assert set(hopper) == {"full", "no-a", "no-c", "no-e"}
    assert set(result["envs"]["walker2d"]) == {"full", "no-a", "no-c"}
    assert math.isclose(hopper["no-e"]["welch_t_vs_full"], -150 / math.sqrt(2 * 10_000 / 3))
    assert hopper["full"]["return_last3"] == 200.0 and hopper["full"]["welch_t_vs_full"] is None
    assert result["envs"]["walker2d"]["no-a"]["duration_median"] == 9.0
    assert math.isclose(hopper["no-c"]["usage_min_mean"], 0.11)
    assert hopper["no-c"]["usage_min_smallest"] == 0.1
    assert result["verdicts"] == {
        "no-a": "keep",  # walker2d's options got short
        "no-c": "drop",
        "no-e": "keep",  # hopper's return fell; one env failing is enough
    }
    # The run directories are scratch: a row whose directory is gone keeps its figures.
    import shutil

    shutil.rmtree(tmp_path / "hopper-no-e")
    again = ablate.table(tmp_path, out, flops=False)
    assert again["envs"]["hopper"]["no-e"] == hopper["no-e"]
    assert again["verdicts"] == result["verdicts"]
    # A group deleted from soc_jax (and from GROUPS) keeps its recorded rows and verdict.
    recorded = json.loads(out.read_text())
    for env in ablate.ENVS:
        gone = {**recorded["envs"][env]["no-c"], "group": "(z) a deleted group"}
        recorded["envs"][env]["no-z"] = {**gone, "overrides": {"gone_key": 1}}
    out.write_text(json.dumps(recorded))
    with_gone = ablate.table(tmp_path, out, flops=False)
    assert with_gone["envs"]["hopper"]["no-z"]["group"] == "(z) a deleted group"
    assert with_gone["verdicts"] == {**result["verdicts"], "no-z": "drop"}
    # Until every env has the row, its verdict is open.
    del recorded["envs"]["walker2d"]["no-z"]
    out.write_text(json.dumps(recorded))
    assert ablate.table(tmp_path, out, flops=False)["verdicts"]["no-z"] == "open"
    table = ablate.markdown(result)
    assert "| hopper | no-e: (e) usage balance | 50 ± 82 (-50/50/150) | -1.84" in (table)


@pytest.mark.parametrize("usage, verdict", [(0.0999, "keep"), (0.10, "drop")])
def test_the_usage_bound_is_inclusive(tmp_path, usage, verdict):
    flat = [[100.0, 200.0, 300.0]] * 3
    for env in ablate.ENVS:
        _run_dir(tmp_path, f"{env}-full", flat, [20.0] * 3, [0.2] * 3)
        _run_dir(tmp_path, f"{env}-no-a", flat, [10.0] * 3, [usage] * 3)
    assert ablate.table(tmp_path, tmp_path / "a.json", flops=False)["verdicts"]["no-a"] == verdict
