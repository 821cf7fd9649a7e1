"""Picking each row's option from per-option arrays, as every option algorithm does."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from soc_jax import options


def test_active_picks_each_row_s_option_under_any_leading_axes():
    values = jnp.arange(2 * 3 * 4, dtype=jnp.float32).reshape(2, 3, 4)  # [T, N, K]
    option = jnp.array([[0, 3, 1], [2, 2, 0]])
    expected = [[0.0, 7.0, 9.0], [14.0, 18.0, 20.0]]  # values[t, n, option[t, n]]
    np.testing.assert_array_equal(options.active(values, option), expected)
    np.testing.assert_array_equal(options.active(values[0], option[0]), expected[0])


def test_active_row_picks_each_row_s_option_vector():
    rows = jnp.arange(2 * 3 * 2, dtype=jnp.float32).reshape(2, 3, 2)  # [B, K, A]
    picked = options.active_row(rows, jnp.array([2, 0]))
    np.testing.assert_array_equal(picked, [[4.0, 5.0], [6.0, 7.0]])
    stacked = jnp.stack([rows, rows + 100.0])  # [T, B, K, A]
    picked = options.active_row(stacked, jnp.array([[2, 0], [1, 1]]))
    np.testing.assert_array_equal(
        picked, [[[4.0, 5.0], [6.0, 7.0]], [[102.0, 103.0], [108.0, 109.0]]]
    )
