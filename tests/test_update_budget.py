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


def test_the_separating_part_sets_each_sac_part_against_its_groups_largest():
    def per_update(gflop):
        parts = {k: {"gflop_per_update": v} for k, v in gflop.items()}
        return {"parts": parts, "gflop_per_update": sum(gflop.values())}

    soc = per_update(
        {
            "critic": 0.3,
            "option-value target": 0.5,
            "termination": 0.1,
            "actor": 0.2,
            "acting": 0.05,
        }  # fmt: skip
    )
    sac = per_update({"critic (with its target)": 0.35, "actor": 0.2})
    sep = budget.separating_part(soc, sac)
    # SAC's critic (0.35) is set against the group's largest SOC part, the target (0.5).
    assert sep["beyond_sac_gflop"] == pytest.approx(
        {
            "option-value target": 0.15,
            "critic": 0.3,
            "termination": 0.1,
            "actor": 0.0,
            "acting": 0.05,
        }  # fmt: skip
    )
    assert sep["part"] == "critic" and sep["total"] == pytest.approx(0.6)
    assert sep["share"] == pytest.approx(0.5)
