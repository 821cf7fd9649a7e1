"""Option-critic's choice of options: epsilon-greedy on Q_Omega in training, greedy at
evaluation. The env step and the trace that take them are option-critic's and PPOC's
(`soc_jax/algos/on_policy/acting.py`)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from soc_jax import options
from soc_jax.algos.on_policy.acting import Choose


def epsilon_greedy(key: jax.Array, q: jax.Array, epsilon: float) -> jax.Array:
    """argmax_w Q_Omega(s, w), or with probability eps a uniform option. [N, K] -> [N] int32."""
    k_explore, k_uniform = jax.random.split(key)
    n, k = q.shape
    uniform = jax.random.randint(k_uniform, (n,), 0, k, jnp.int32)
    explore = jax.random.uniform(k_explore, (n,)) < epsilon
    return jnp.where(explore, uniform, options.greedy_options(q))


def epsilon_greedy_choice(epsilon: float) -> Choose:
    return lambda key, params, x, q: epsilon_greedy(key, q, epsilon)


def greedy_on_q(params: Any, x: jax.Array, q: jax.Array) -> jax.Array:
    del params, x
    return options.greedy_options(q)
