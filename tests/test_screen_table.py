"""experiments/screen_table.py: the last-three-evaluations statistic and Welch's t, by hand."""

import math

import experiment_scripts

from soc_jax.config_checks import SECTION_FIELD

screen_table = experiment_scripts.load("screen_table")


def test_last_three_evaluations_up_to_a_step():
    steps = [10, 20, 30, 40, 50]
    returns = [[1.0, 2.0, 3.0, 4.0, 50.0], [0.0, 0.0, 6.0, 6.0, 6.0]]
    # Up to step 40: evaluations 20, 30, 40; the one at 50 is past the screened budget.
    assert screen_table.last_mean_per_seed(steps, returns, 40) == [3.0, 4.0]


def test_welch_t_hand_computed():
    a, b = [1.0, 2.0, 3.0], [2.0, 4.0, 6.0]
    # means 2 and 4; sample variances 1 and 4; t = -2 / sqrt(1/3 + 4/3)
    assert math.isclose(screen_table.welch_t(a, b), -2.0 / math.sqrt(5.0 / 3.0))


def test_a_variant_is_what_differs_from_the_env_preset():
    preset = screen_table.env_defaults("hopper")
    section = {**preset[SECTION_FIELD], "termination_option": "assigned"}
    config = {**preset, SECTION_FIELD: section, "total_steps": 5, "run_dir": "x"}
    # Where a run ran and for how long is not what it trained.
    assert screen_table.variant_of(config, preset) == {"termination_option": "assigned"}
    assert screen_table.variant_of(preset, preset) == {}


def test_training_option_figures_come_from_the_last_train_chunk():
    records = [
        {
            "kind": "train",
            "options/usage_0": [0.9, 0.1],
            "options/usage_1": [0.1, 0.9],
            "options/duration": [3.0, 5.0],
        },
        {"kind": "eval"},
        {
            "kind": "train",
            "options/usage_0": [0.7, 0.4],
            "options/usage_1": [0.3, 0.6],
            "options/duration": [2.0, None],
        },
    ]
    # Per seed the smallest usage is 0.3 and 0.4; seed 1's duration is missing (no termination).
    got = screen_table.training_options(records)
    assert math.isclose(got["train_usage_min"], 0.35) and got["train_duration"] == 2.0
    assert screen_table.training_options([{"kind": "eval"}])["train_usage_min"] is None


def test_runs_are_held_to_the_chosen_column_of_the_comparison(tmp_path):
    import json

    import pytest

    run = tmp_path / "run"
    run.mkdir()
    config = {**screen_table.env_defaults("bandit"), "learning_starts": 0, "chunk_steps": 10}
    (run / "config.json").write_text(json.dumps(config))
    evals = [{"kind": "eval", "step": t, "eval/episode_return": [t, t + 1.0]} for t in (10, 20, 30)]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in evals))
    steps = [10, 20, 30]
    baseline = {
        "algos": {
            "soc": {"steps": steps, "returns": [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]},
            "soc-paper": {"steps": steps, "returns": [[3.0, 3.0, 3.0], [6.0, 6.0, 6.0]]},
        }
    }
    # Per seed, the mean of the last three evaluations: the run's 20 and 21.
    row = screen_table.summarize(run, baseline)
    assert row["baseline_cell"] == "soc-paper" and row["baseline_return_last3"] == 4.5
    assert row["return_last3_per_seed"] == [20.0, 21.0]
    assert screen_table.summarize(run, baseline, "soc")["baseline_return_last3"] == 0.5
    with pytest.raises(SystemExit, match=r"--cell ppoc: not in the baseline's columns \(soc, "):
        screen_table.summarize(run, baseline, "ppoc")


def test_a_baseline_run_reads_its_keys_from_the_algorithm_section(tmp_path):
    import json

    preset = screen_table.env_defaults("bandit", "adinfohrl")
    saved = {**preset, "algo_section": {**preset["algo_section"], "option_window": 7}}
    # A baseline's own keys count as the CLI takes them, flat beside the shared ones.
    assert screen_table.variant_of(saved, preset) == {"option_window": 7}
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({**saved, "chunk_steps": 10}))
    starts = saved["algo_section"]["learning_starts"]
    records = [
        {"kind": "train", "step": starts + 10, "perf/env_steps_per_s": 1.0},  # the warm-up's
        {"kind": "train", "step": starts + 20, "perf/env_steps_per_s": 5.0},
        {"kind": "eval", "step": 20, "eval/episode_return": [2.0, 4.0]},
    ]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    baseline = {"algos": {"soc": {"steps": [20], "returns": [[1.0], [1.0]]}}}
    row = screen_table.summarize(run, baseline, "soc")
    assert row["algo"] == "adinfohrl" and row["variant"] == {"option_window": 7}
    assert row["env_steps_per_s"] == 5.0 and row["return_last3"] == 3.0
