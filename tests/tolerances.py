"""How close two computations of one quantity must be in a test, and which must be equal.

The rule. A float32 result that sums n terms of magnitude m carries a rounding error of up to
about n * eps * m, eps = 2**-23 = 1.2e-7. Two programs that compute the same sum (a routed gather
against the dense form, a fused loss against its spelled-out reference, a vmapped update against
a solo one) round differently: XLA reassociates and fuses their sums, and the order it picks
depends on the program and on the CPU (the vector width). So a comparison of two float32
programs must allow n * eps * m in absolute terms, m being the size of the terms summed, not
of the result: an entry whose terms cancel to near zero gets no help from a relative tolerance.
An `rtol` of 1e-5 with `atol` of 1e-6 holds on one machine and fails on the next when a
gradient entry sums a few hundred terms of size 1.

Three kinds of comparison, and what each test uses:

- Algebra: two formulations that must agree as mathematics, where the test is about the
  formulas and not the rounding. Compare them in float64 (`with jax.enable_x64(True)`, inputs
  through `float64`), where rounding is ~1e-16 and `FLOAT64` separates a wrong formula from
  rounding by six orders of magnitude on any CPU.
- Float32 against float32, or against a reference: `float32(terms, scale)`, which states the
  estimate above in the comparison itself. `terms` is the longest sum that feeds an entry (a
  batch mean over B rows, a layer over its fan-in, both for a backpropagated gradient), `scale`
  the magnitude of its terms. The bound is a worst case; typical errors are sqrt(n) times
  smaller, so it fails only on a real difference.
- Bitwise (`np.testing.assert_array_equal`, `chex.assert_trees_all_equal`): the same compiled
  program run again, which XLA's CPU backend makes deterministic. Resume against an
  uninterrupted run, golden runs against a recorded commit, a sharded program against its
  unsharded twin where both compile to the same arithmetic, a checkpoint restored against what
  was saved. There any tolerance would hide the bugs these tests exist for: a dropped random
  key, a buffer restored one row off, a stream advanced twice.

Hand-computed values of a few float32 operations on exact inputs (`loss == 1.25`) keep a plain
`rtol=1e-6` (8 ulps): their sums have a handful of terms of the result's own size.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

EPS32 = float(np.finfo(np.float32).eps)
# Float64 rounding of the small programs the tests run is ~1e-15; a wrong formula is off by far
# more than this.
FLOAT64 = {"rtol": 1e-9, "atol": 1e-12}


def float32(terms: int, scale: Any = 1.0) -> dict[str, float]:
    """`assert_allclose` keywords for two float32 computations whose entries each sum at most
    `terms` terms of magnitude at most `scale` (a number, or an array whose largest |entry|
    stands for it): the worst-case rounding n * eps * m, in absolute terms and, for entries
    larger than `scale`, relative ones."""
    magnitude = float(np.max(np.abs(np.asarray(scale, np.float64))))
    if terms < 1 or not np.isfinite(magnitude):
        raise ValueError(f"terms={terms}, scale={scale}: expected terms >= 1 and a finite scale")
    bound = terms * EPS32
    return {"rtol": bound, "atol": bound * magnitude}


def float64(tree: Any) -> Any:
    """Every floating leaf of `tree` as float64 (call inside `jax.enable_x64(True)`)."""

    def cast(leaf: Any) -> Any:
        if jnp.issubdtype(jnp.result_type(leaf), jnp.floating):
            return jnp.asarray(leaf, jnp.float64)
        return leaf

    return jax.tree.map(cast, tree)
