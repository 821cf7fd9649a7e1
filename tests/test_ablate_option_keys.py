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


def test_confirm_compares_the_remaining_set_with_the_whole_one_on_each_finished_env(tmp_path):
    runs, results = tmp_path / "preset", tmp_path / "results"
    results.mkdir()
    out = results / "ablation.json"
    whole = {"return_last3_per_seed": [100.0, 200.0, 300.0]}
    out.write_text(json.dumps({"envs": {"hopper": {"full": whole}}, "verdicts": {}}))
    # ant's 200k cell: the last three evaluations up to 100k are 80k-100k, 150 per seed above
    # the 110k-200k ones that confirm must not read.
    steps = list(range(10_000, 200_001, 10_000))
    returns = [[base + (150.0 if s <= 100_000 else 0.0) for s in steps] for base in (0, 100, 200)]
    cell = {"steps": steps, "returns": returns}
    (results / "ant.json").write_text(json.dumps({"algos": {"soc": cell}}))
    _run_dir(runs, "hopper-full", [[150.0, 250.0, 350.0]] * 3, [12.0, 11.0, 30.0], [0.2] * 3)
    _run_dir(runs, "ant-full", [[150.0, 250.0, 350.0]] * 3, [9.0, 9.5, 30.0], [0.3] * 3)
    # walker2d stopped part-way: left out, as is an env never started.
    _run_dir(runs, "walker2d-full", [[0.0] * 3] * 3, [20.0] * 3, [0.2] * 3, steps=(6e4, 7e4, 8e4))
    rows = ablate.confirm(runs, out, flops=False)["preset"]
    assert set(rows) == {"hopper", "ant"}
    assert math.isclose(rows["hopper"]["welch_t_vs_full"], 50 / math.sqrt(2 * 10_000 / 3))
    assert rows["hopper"]["holds"] and rows["hopper"]["duration_median"] == 12.0
    assert rows["ant"]["reference_per_seed"] == [150.0, 250.0, 350.0]
    assert rows["ant"]["welch_t_vs_full"] == 0.0
    assert not rows["ant"]["holds"]  # a median of 9.5 steps
    saved = json.loads(out.read_text())
    assert saved["preset"] == rows and saved["envs"]["hopper"]["full"] == whole
    assert "| ant | 250 ± 82 | 250 ± 82 | 0.00 | 9.5 | 0.30 (0.30) | — | no |" in (
        ablate.confirm_markdown(rows)
    )
