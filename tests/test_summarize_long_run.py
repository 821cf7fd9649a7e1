"""experiments/summarize_long_run.py: the first evaluation whose mean over seeds reaches SOC's."""

import json

import experiment_scripts

summarize_long_run = experiment_scripts.load("summarize_long_run")


def _run_dir(tmp_path, evals):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(
        json.dumps({"algo": "option_critic", "env": "hopper", "num_seeds": 2})
    )
    lines = [json.dumps({"kind": "train", "step": 5, "train/episode_return": [9e9, 9e9]})]
    lines += [
        json.dumps({"kind": "eval", "step": step, "eval/episode_return": returns})
        for step, returns in evals
    ]
    (run / "metrics.jsonl").write_text("\n".join(lines) + "\n")
    return run


def test_first_step_whose_seed_mean_reaches_the_reference(tmp_path):
    # Seed means 50, 95, 110, 90: 100 is first reached at step 30 (one seed alone at 20 is
    # not enough); training rows never count.
    run = _run_dir(tmp_path, [(10, [40, 60]), (20, [150, 40]), (30, [100, 120]), (40, [90, 90])])
    reference = {"budget": 200, "algos": {"soc": {"final_return": 100.0}}}
    out = summarize_long_run.summarize(run, reference)
    assert out["first_step_reaching_soc"] == 30
    assert out["mean_returns"] == [50.0, 95.0, 110.0, 90.0]
    assert out["best_mean_return"] == 110.0
    assert (out["algo"], out["soc_budget"]) == ("option_critic", 200)


def test_never_reached_is_none(tmp_path):
    run = _run_dir(tmp_path, [(10, [1, 2])])
    out = summarize_long_run.summarize(run, {"budget": 5, "algos": {"soc": {"final_return": 3}}})
    assert out["first_step_reaching_soc"] is None
