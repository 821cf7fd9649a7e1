"""experiments/profile_update.py's SOC variants on the bandit probe env at batch 8: the variant
without the non-finite skip still runs `update_step`, and counts fewer FLOPs than the real one."""

import pathlib
import sys

import jax
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "experiments"))

import profile_update  # noqa: E402


def _moved(before, after) -> bool:
    pairs = zip(jax.tree.leaves(before), jax.tree.leaves(after), strict=True)
    return any(not np.allclose(a, b) for a, b in pairs)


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
