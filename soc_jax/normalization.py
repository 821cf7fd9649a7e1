"""Running mean/std of x = [s, a] (obs normaliser of the nets, input normaliser of the assigner)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from soc_jax.types import RunningStats

_STD_EPS = 1e-2  # floor on the std: constant observation entries must not blow up


def init_stats(size: int) -> RunningStats:
    return RunningStats(count=jnp.zeros(()), mean=jnp.zeros(size), m2=jnp.zeros(size))


def update_stats(
    stats: RunningStats, x: jax.Array, weights: jax.Array | None = None
) -> RunningStats:
    """Merge a batch x [N, D] (Chan et al.'s parallel variance update); rows with weight 0 count
    as absent (weights [N] of 0 or 1, default all 1)."""
    w = jnp.ones(x.shape[0], x.dtype) if weights is None else weights.astype(x.dtype)
    n = jnp.sum(w)
    batch_mean = jnp.sum(w[:, None] * x, axis=0) / jnp.maximum(n, 1.0)
    batch_m2 = jnp.sum(w[:, None] * (x - batch_mean) ** 2, axis=0)
    count = stats.count + n
    delta = batch_mean - stats.mean
    safe_count = jnp.maximum(count, 1.0)
    mean = stats.mean + delta * n / safe_count
    m2 = stats.m2 + batch_m2 + delta**2 * stats.count * n / safe_count
    return RunningStats(count=count, mean=mean, m2=m2)


def std(stats: RunningStats) -> jax.Array:
    return jnp.maximum(jnp.sqrt(stats.m2 / jnp.maximum(stats.count, 1.0)), _STD_EPS)


def normalize(stats: RunningStats, x: jax.Array) -> jax.Array:
    """(x - mean) / std over the leading entries of the stats that x covers; identity at first."""
    d = x.shape[-1]
    mean, scale = stats.mean[:d], std(stats)[:d]
    seen = stats.count > 0
    return jnp.where(seen, (x - mean) / scale, x)
