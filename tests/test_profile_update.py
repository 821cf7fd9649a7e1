"""experiments/profile_update.py's SOC variants on the bandit probe env at batch 8: the variant
without the non-finite skip still runs `update_step`, and counts fewer FLOPs than the real one."""

import pathlib
import sys

import jax
import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "experiments"))

import profile_update  # noqa: E402


def _moved(before, after) -> bool:
    pairs = zip(jax.tree.leaves(before), jax.tree.leaves(after), strict=True)
    return any(not np.allclose(a, b) for a, b in pairs)


# Compiles two SOC update programs for a profiling tool, not a training path: make test-all.
@pytest.mark.slow
def test_the_ungated_variant_trains_and_drops_the_skips_work():
    runs = {}
    for gate in (True, False):
        scan, state, flops = profile_update.soc_variant(
            "bandit", num_options=1, batch=8, updates=2, gate=gate, vmapped=False
        )
        params, _ = scan(state, jax.random.key(0))
        assert _moved(state.params, params)
        runs[gate] = flops
    assert 0 < runs[False] < runs[True]


def test_the_report_divides_each_variant_by_brax_round_by_round():
    twin = "soc-k4 (A/A twin)"
    speed = [1.0, 2.0, 0.5, 1.0, 1.5]  # the machine's, per round
    rates = {
        "soc-k4": [100.0 * s for s in speed],
        profile_update.BRAX: [200.0 * s for s in speed],
        twin: [100.0 * s for s in speed],
    }
    lines = profile_update.report({"rates": rates}, {"soc-k4": 0.9e9}, twin)
    k4 = next(line for line in lines if line.startswith("soc-k4 "))
    assert k4.split()[1:] == ["100.0", "0.900", "0.500", "[0.500,", "0.500]"]
    assert lines[-1].startswith("5 rounds; intervals min-max; A/A 1.000 [1.000, 1.000]")
