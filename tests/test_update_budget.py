"""experiments/update_budget.py: a part's FLOPs and its timed scan, and the budget's arithmetic
on parts and rates given by hand."""

import math

import experiment_scripts
import jax.numpy as jnp
import pytest

budget = experiment_scripts.load("update_budget")
Part = budget.Part


def test_a_part_counts_one_calls_flops_and_times_a_scan_over_its_inputs():
    consts = jnp.ones((4, 8))
    xs = jnp.ones((5, 8, 3))  # 5 different inputs
    part = budget._part(lambda c, x: c @ x, consts, xs, per_update=0.125)
    assert part.flops == 2 * 4 * 8 * 3  # one [4, 8] x [8, 3] product, not five
    assert part.per_update == 0.125 and part.run() == 5.0


def _parts():
    none = lambda: 0.0  # noqa: E731  (not run: the rates below stand for its rounds)
    return {
        "critic": Part(none, 2e9, 1.0),
        "acting": Part(none, 4e9, 0.25),
        budget.WHOLE: Part(none, 9e9, 1.0),
    }


def test_the_summary_weighs_each_part_by_its_calls_per_update_and_leaves_the_whole_out():
    rates = {"critic": [100.0, 200.0, 400.0], "acting": [50.0] * 3, budget.WHOLE: [10.0] * 3}
    s = budget.summary(_parts(), rates)
    critic, acting = s["parts"]["critic"], s["parts"]["acting"]
    assert critic["ms_per_call"] == 5.0 and critic["ms_per_call_interval"] == [2.5, 10.0]
    assert acting["ms_per_call"] == 20.0 and acting["ms_per_update"] == 5.0
    assert acting["gflop_per_update"] == 1.0
    assert s["gflop_per_update"] == 3.0 and s["ms_per_update"] == 10.0
    assert math.isclose(critic["flop_share"], 2 / 3) and critic["time_share"] == 0.5
    assert "flop_share" not in s["parts"][budget.WHOLE]


def test_the_separating_part_is_k4s_largest_excess_over_the_same_part_at_k1():
    def per_update(gflop):
        parts = {k: {"gflop_per_update": v} for k, v in gflop.items()}
        return {"parts": parts, "gflop_per_update": sum(gflop.values())}

    k4 = per_update({"option-value target": 0.33, "critic": 0.21, "termination": 0.1})
    k1 = per_update({"option-value target": 0.11, "critic": 0.2})
    sac = per_update({"critic (with its target)": 0.3})
    sep = budget.separating_part(k4, k1, sac)
    # termination has no K = 1 part: all of its 0.1 is beyond
    assert sep["beyond_k1_gflop"] == pytest.approx(
        {"option-value target": 0.22, "critic": 0.01, "termination": 0.1}
    )
    assert sep["part"] == "option-value target"
    assert sep["total"] == pytest.approx(0.34) and sep["share"] == pytest.approx(0.22 / 0.34)
    assert sep["k1_beyond_sac_gflop"] == pytest.approx(0.01)
