"""experiments/aggregate.py: rliable's interval estimates on hand-made results files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from experiment_scripts import load

aggregate = load("aggregate")

REPS = 300  # enough for the properties below; rliable's default is 50,000


def results(env: str, finals: dict[str, list[float]], steps: int = 3) -> dict:
    """A compare.py results file whose curves end at the given final returns."""
    algos = {}
    for algo, values in finals.items():
        returns = [list(np.linspace(0.0, v, steps)) for v in values]
        algos[algo] = {
            "seeds": list(range(len(values))),
            "steps": [10_000 * (i + 1) for i in range(steps)],
            "returns": returns,
            "final_returns": values,
        }
    return {"env": env, "budget": 200_000, "backend": "mjx", "num_seeds": 3, "algos": algos}


def write(tmp_path, *files_, floors=None):
    for r in files_:
        (tmp_path / f"{r['env']}.json").write_text(json.dumps(r))
    if floors is not None:
        (tmp_path / aggregate.RANDOM_FILE).write_text(json.dumps(floors))
    return tmp_path


def test_per_env_iqm_trims_a_quarter_each_side_and_its_interval_holds_it():
    scores = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 100.0]
    cells = aggregate.per_env(results("hopper", {"soc": scores}), REPS, seed=0)["soc"]
    assert cells["seeds"] == 8
    assert cells["iqm"] == pytest.approx(4.5)  # mean of 3, 4, 5, 6
    assert cells["mean"] == pytest.approx(16.0)
    for point, (low, high) in ((cells["iqm"], cells["iqm_ci"]), (cells["mean"], cells["mean_ci"])):
        assert 1.0 <= low <= point <= high <= 100.0


def test_the_fast_iqm_and_improvement_probability_equal_rlibles_own():
    from rliable import metrics

    rng = np.random.default_rng(0)
    for runs, tasks in ((3, 1), (5, 4), (8, 5), (10, 2)):
        x = rng.normal(size=(runs, tasks)).round(1)  # rounding makes ties
        y = rng.normal(size=(runs + 2, tasks)).round(1)
        assert aggregate.iqm(x) == pytest.approx(metrics.aggregate_iqm(x))
        assert aggregate.iqm(x, axis=0) == pytest.approx(
            [metrics.aggregate_iqm(x[:, [t]]) for t in range(tasks)]
        )
        assert aggregate.probability_of_improvement(x, y) == pytest.approx(
            metrics.probability_of_improvement(x, y)
        )


def test_normalised_scores_put_random_at_zero_and_sac_at_one_even_for_negative_returns():
    reacher = results("reacher", {"brax-sac": [-40.0, -60.0], "soc": [-30.0, -30.0]})
    matrix, seeds = aggregate.common_matrix([reacher], {"reacher": -900.0}, "soc")
    assert seeds == [0, 1]
    assert matrix[:, 0] == pytest.approx([870 / 850, 870 / 850])  # above SAC's mean: above 1
    sac, _ = aggregate.common_matrix([reacher], {"reacher": -900.0}, "brax-sac")
    assert sac.mean() == pytest.approx(1.0)


def test_the_across_env_matrix_keeps_the_seeds_every_env_holds_and_needs_every_env():
    hopper = results("hopper", {"brax-sac": [1.0, 2.0, 3.0], "soc": [1.0, 2.0, 3.0, 4.0, 5.0]})
    ant = results("ant", {"brax-sac": [1.0, 2.0, 3.0], "soc": [1.0, 2.0, 3.0]})
    floors = {"hopper": 0.0, "ant": 0.0}
    matrix, seeds = aggregate.common_matrix([hopper, ant], floors, "soc")
    assert seeds == [0, 1, 2] and matrix.shape == (3, 2)
    no_ppo = aggregate.common_matrix([hopper, ant], floors, "brax-ppo")
    no_floor = aggregate.common_matrix([hopper, ant], {"hopper": 0.0}, "soc")
    assert no_ppo is None and no_floor is None


def test_probability_of_improvement_is_one_for_a_dominating_algo_and_half_against_itself():
    finals = {
        "brax-sac": [10.0, 11.0, 12.0],
        "soc": [20.0, 21.0, 22.0],
        "brax-ppo": [10.0, 11.0, 12.0],
    }
    all_results = [results("hopper", finals), results("walker2d", finals)]
    floors = {"hopper": 0.0, "walker2d": 0.0}
    summary, matrices = aggregate.across_envs(all_results, floors, REPS, seed=0)
    assert set(matrices) == {"soc", "brax-sac", "brax-ppo"}
    assert summary["p_improvement"]["soc > brax-sac"]["p"] == pytest.approx(1.0)
    assert summary["p_improvement"]["soc > brax-sac"]["ci"] == pytest.approx([1.0, 1.0])
    assert summary["algos"]["brax-sac"]["mean"] == pytest.approx(1.0)
    assert summary["algos"]["soc"]["iqm"] == pytest.approx(21 / 11)
    same = {"brax-sac": [10.0, 11.0, 12.0], "soc": [10.0, 11.0, 12.0]}
    tied, _ = aggregate.across_envs([results("hopper", same)], {"hopper": 0.0}, REPS, seed=0)
    assert tied["p_improvement"]["soc > brax-sac"]["p"] == pytest.approx(0.5)


def test_curve_bands_bracket_the_iqm_at_every_evaluation():
    returns = [[0.0, 10.0, 20.0], [2.0, 12.0, 26.0], [1.0, 14.0, 23.0]]
    iqm, ci = aggregate.curve_bands(returns, REPS, seed=0)
    assert iqm == pytest.approx(np.mean(returns, axis=0))  # 3 seeds: trim_mean cuts none
    assert np.all(ci[0] <= iqm) and np.all(iqm <= ci[1])
    assert np.all(ci[0] >= np.min(returns, axis=0)) and np.all(ci[1] <= np.max(returns, axis=0))


def test_the_report_writes_its_json_and_figures_and_names_a_missing_floor(tmp_path, capsys):
    finals = {"brax-sac": [10.0, 11.0, 12.0], "soc": [9.0, 13.0, 15.0]}
    out = write(tmp_path, results("hopper", finals), results("ant", finals))
    with pytest.raises(SystemExit, match="aggregate.py random"):
        aggregate.main(["--results-dir", str(out), "--reps", str(REPS)])
    write(out, floors={"hopper": 1.0, "ant": -5.0})
    assert aggregate.main(["--results-dir", str(out), "--reps", str(REPS)]) == 0
    summary = json.loads((out / aggregate.OUT_FILE).read_text())
    assert summary["bootstrap_reps"] == REPS
    assert set(summary["per_env"]) == {"ant", "hopper"}
    assert summary["random_policy"] == {"ant": -5.0, "hopper": 1.0}
    for png in (aggregate.PROFILE_FILE, aggregate.CURVES_FILE):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = capsys.readouterr().out
    for line in ("| hopper |", "| normalised IQM |", "| P(soc > brax-sac) |"):
        assert line in table


def test_random_actions_on_the_bandit_score_the_expected_reward_of_one_step():
    # r(a) = 1 - (a - 0.5)^2 with a ~ U[-1, 1]: E r = 1 - (1/3 + 1/4) = 5/12. Every episode is one
    # step, so summing past the first episode's end would give about 1000 x 5/12.
    value = aggregate.random_return("bandit")
    assert value == pytest.approx(5 / 12, abs=0.12)
