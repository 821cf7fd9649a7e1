"""experiments/xla_cost.py: the FLOP count of a matmul by hand, and a random buffer's fill."""

import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "experiments"))

import xla_cost  # noqa: E402

from soc_jax import buffer as buffer_lib  # noqa: E402


def test_compiled_flops_counts_a_matmul_by_hand():
    m, k, n = 8, 16, 4
    a, b = jnp.ones((m, k)), jnp.ones((k, n))
    compiled = jax.jit(jnp.matmul).lower(a, b).compile()
    # m * n outputs, each k multiplies and k adds
    assert xla_cost.compiled_flops(compiled) == 2 * m * k * n


def test_random_fill_bounds_floats_keeps_integers_and_sets_the_size():
    example = {"obs": jnp.zeros(3), "option": jnp.zeros((), jnp.int32)}
    buffer = buffer_lib.init_buffer(example, 50)
    filled = xla_cost.random_fill(buffer, 20, bound=0.5)
    obs = np.asarray(filled.data["obs"])
    assert obs.shape == (50, 3)
    assert np.all(np.abs(obs) <= 0.5) and np.any(obs == 0.5) and np.std(obs) > 0.1
    assert np.all(np.asarray(filled.data["option"]) == 0)
    assert int(filled.size) == 20 and filled.size.dtype == buffer.size.dtype
    unbounded = np.asarray(xla_cost.random_fill(buffer, 20).data["obs"])
    assert np.abs(unbounded).max() > 0.5  # 150 standard normals: P(all within 0.5) ~ 1e-40
