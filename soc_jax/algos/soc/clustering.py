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


def balanced_target(q: jax.Array, iterations: int) -> jax.Array:
    """A target whose clusters carry equal mass: Sinkhorn-Knopp on q^2. [N, K] -> [N, K]

    Alternately makes every cluster's total mass N/K and every row a distribution, `iterations`
    times (rows last, so each row sums to 1 exactly and the columns to N/K to the method's
    tolerance). DEC's `target_distribution` divides q^2 once by the soft frequency f_w, which
    leaves a cluster that owns few points small; the iterations remove that imbalance. Computed
    in logs, so a q of 1e-30 stays finite.
    """
    n, k = q.shape
    log_column_mass = jnp.log(n / k)

    def normalise(log_p: jax.Array, _: None) -> tuple[jax.Array, None]:
        log_p = log_p - jax.nn.logsumexp(log_p, axis=0, keepdims=True) + log_column_mass
        return log_p - jax.nn.logsumexp(log_p, axis=1, keepdims=True), None

    log_p = 2.0 * jnp.log(jnp.maximum(q, 1e-30))
    log_p = log_p - jax.nn.logsumexp(log_p, axis=1, keepdims=True)
    return jnp.exp(jax.lax.scan(normalise, log_p, None, length=iterations)[0])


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


def silhouette(z: jax.Array, labels: jax.Array, valid: jax.Array, k: int) -> jax.Array:
    """Mean silhouette (b - a) / max(a, b) of the valid points of a hard clustering. []

    a: mean distance to the other points of its own cluster; b: the smallest mean distance to
    the points of another non-empty cluster. A point alone in its cluster scores 0 (as in
    scikit-learn); with fewer than two non-empty clusters the score is undefined: NaN.
    z [M, d], labels [M] int, valid [M] bool.
    """
    dist = jnp.sqrt(jnp.maximum(squared_distances(z, z), 0.0))  # [M, M]
    members = jax.nn.one_hot(labels, k) * valid[:, None]  # [M, K]
    counts = jnp.sum(members, axis=0)  # [K]
    sums = dist @ members  # [M, K]: distance from each point to all members of each cluster
    own = jax.nn.one_hot(labels, k).astype(bool)
    own_count = jnp.sum(jnp.where(own, counts, 0.0), axis=-1)
    a = jnp.sum(jnp.where(own, sums, 0.0), axis=-1) / jnp.maximum(own_count - 1.0, 1.0)
    other_means = jnp.where(own | (counts == 0), jnp.inf, sums / jnp.maximum(counts, 1.0))
    b = jnp.min(other_means, axis=-1)
    score = jnp.where(
        (own_count > 1) & jnp.isfinite(b), (b - a) / jnp.maximum(jnp.maximum(a, b), 1e-12), 0.0
    )
    mean = jnp.sum(valid * score) / jnp.maximum(jnp.sum(valid), 1.0)
    return jnp.where(jnp.sum(counts > 0) >= 2, mean, jnp.nan)
