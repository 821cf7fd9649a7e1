"""Option choice when acting and termination sampling: what every option algorithm shares."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp


def entropy(pi: jax.Array) -> jax.Array:
    """H(pi) in nats along the last axis. [..., K] -> [...]."""
    return -jnp.sum(pi * jnp.log(jnp.maximum(pi, 1e-12)), axis=-1)


def option_logits(q_omega: jax.Array, temperature: Any, bias: jax.Array | None) -> jax.Array:
    """pi_Omega's logits Q_Omega / T + b (b: the usage-balance bias, None where it is off)."""
    logits = q_omega / temperature
    return logits if bias is None else logits + bias


def choose_options(
    key: jax.Array,
    q_omega: jax.Array,
    temperature: float,
    epsilon: float,
    bias: jax.Array | None = None,
) -> jax.Array:
    """w ~ (1 - eps) softmax(Q_Omega(s, .) / temperature + b) + eps uniform. [N, K] -> [N]."""
    k = q_omega.shape[-1]
    pi = jax.nn.softmax(option_logits(q_omega, temperature, bias), axis=-1)
    probs = (1.0 - epsilon) * pi + epsilon / k
    return jax.random.categorical(key, jnp.log(probs), axis=-1).astype(jnp.int32)


def greedy_options(
    q_omega: jax.Array, temperature: Any = 1.0, bias: jax.Array | None = None
) -> jax.Array:
    """argmax_w of pi_Omega's logits, the evaluation-time option choice: argmax_w of
    Q_Omega(s, w) / T + b, the usage bias b included (it is part of the option policy that
    training runs). [N, K] -> [N]."""
    return jnp.argmax(option_logits(q_omega, temperature, bias), axis=-1).astype(jnp.int32)


def active(values: jax.Array, option: jax.Array) -> jax.Array:
    """Each row's value for its option w, e.g. beta_w(s'). [..., K], [...] -> [...]."""
    return jnp.take_along_axis(values, option[..., None], axis=-1)[..., 0]


def active_row(rows: jax.Array, option: jax.Array) -> jax.Array:
    """Each row's vector for its option w, e.g. the mean mu_w(s) of its policy.
    [..., K, D], [...] -> [..., D]."""
    return jnp.take_along_axis(rows, option[..., None, None], axis=-2)[..., 0, :]


def sample_termination(key: jax.Array, beta: jax.Array, option: jax.Array) -> jax.Array:
    """Ends the active option with probability beta_w(s'). beta [N, K], option [N] -> [N] bool."""
    beta_w = active(beta, option)
    return jax.random.uniform(key, beta_w.shape) < beta_w


def deterministic_termination(beta: jax.Array, option: jax.Array) -> jax.Array:
    """Ends the active option where beta_w(s') > 0.5: the deterministic counterpart of sampling.
    beta [N, K], option [N] -> [N] bool."""
    return active(beta, option) > 0.5


def evaluation_termination(
    key: jax.Array, beta: jax.Array, option: jax.Array, mode: str
) -> jax.Array:
    """How an option ends at evaluation (`eval_termination`): `sample` draws from beta_w(s'),
    so an option keeps the duration it has in training; `threshold` ends it where beta > 0.5,
    which never ends an option whose beta stays below one half (a learned beta of 0.1 lasts
    about 10 steps when sampled and the whole episode when thresholded)."""
    if mode == "threshold":
        return deterministic_termination(beta, option)
    return sample_termination(key, beta, option)
