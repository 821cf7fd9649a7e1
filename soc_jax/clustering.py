"""DEC's Student-t soft assignment, its sharpened target, and k-means (k-means++, Lloyd) in JAX."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def squared_distances(z: jax.Array, centres: jax.Array) -> jax.Array:
    """|z_i - u_w|^2, [N, d] x [K, d] -> [N, K]."""
    return jnp.sum((z[:, None, :] - centres[None, :, :]) ** 2, axis=-1)


def soft_assignment(z: jax.Array, centres: jax.Array, nu: float = 1.0) -> jax.Array:
    """q_iw = (1 + |z_i - u_w|^2 / nu)^(-(nu+1)/2), normalised over w (paper eq 1). [N, K]."""
    log_kernel = -0.5 * (nu + 1.0) * jnp.log1p(squared_distances(z, centres) / nu)
    return jax.nn.softmax(log_kernel, axis=-1)


def target_distribution(q: jax.Array) -> jax.Array:
    """p_iw = (q_iw^2 / f_w) / sum_w' (q_iw'^2 / f_w'), f_w = sum_i q_iw (paper eq 2). [N, K]."""
    weight = q**2 / jnp.sum(q, axis=0, keepdims=True)
    return weight / jnp.sum(weight, axis=1, keepdims=True)


def kmeans_plus_plus(key: jax.Array, x: jax.Array, k: int) -> jax.Array:
    """k-means++ seeding: each new centre drawn with probability proportional to D(x)^2. [k, d]."""
    keys = jax.random.split(key, k)
    first = x[jax.random.randint(keys[0], (), 0, x.shape[0])]
    centres = jnp.zeros((k, x.shape[1]), x.dtype).at[0].set(first)

    def pick(centres: jax.Array, xs: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, None]:
        i, key = xs
        d2 = squared_distances(x, centres)  # [N, k]
        chosen = jnp.arange(k) < i  # only the centres picked so far count
        nearest = jnp.min(jnp.where(chosen[None, :], d2, jnp.inf), axis=1)
        logits = jnp.log(jnp.maximum(nearest, 1e-12))
        return centres.at[i].set(x[jax.random.categorical(key, logits)]), None

    # A scan over the keys, not a fori_loop indexing them: each key is consumed exactly once,
    # which `jax.debug_key_reuse` can see.
    return jax.lax.scan(pick, centres, (jnp.arange(1, k), keys[1:]))[0]


def lloyd(x: jax.Array, centres: jax.Array, iterations: int) -> jax.Array:
    """Lloyd iterations from `centres`; an emptied cluster keeps its centre."""

    def step(_: int, centres: jax.Array) -> jax.Array:
        nearest = jnp.argmin(squared_distances(x, centres), axis=1)
        members = jax.nn.one_hot(nearest, centres.shape[0])
        counts = jnp.sum(members, axis=0)  # [k]
        sums = members.T @ x  # [k, d]
        return jnp.where(counts[:, None] > 0, sums / jnp.maximum(counts[:, None], 1.0), centres)

    return jax.lax.fori_loop(0, iterations, step, centres)


def kmeans(key: jax.Array, x: jax.Array, k: int, iterations: int) -> jax.Array:
    """k-means++ seeding then Lloyd iterations. [k, d]."""
    return lloyd(x, kmeans_plus_plus(key, x, k), iterations)


def inertia(x: jax.Array, centres: jax.Array) -> jax.Array:
    """Mean squared distance to the nearest centre."""
    return jnp.mean(jnp.min(squared_distances(x, centres), axis=1))
