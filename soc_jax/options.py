"""Option choice when acting, termination sampling, and which option each stored tuple trains."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from soc_jax import clustering, normalization
from soc_jax.networks import Assigner


def temperature(params: Any, fixed: float) -> jax.Array | float:
    """T of pi_Omega: the learned one where it exists (target_option_entropy > 0), else the
    configured `option_temperature`."""
    if params.log_option_temperature is None:
        return fixed
    return jnp.exp(params.log_option_temperature)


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
    """argmax_w of pi_Omega's logits, the evaluation-time option choice: argmax_w Q_Omega(s, w)
    without a usage-balance bias. [N, K] -> [N]."""
    return jnp.argmax(option_logits(q_omega, temperature, bias), axis=-1).astype(jnp.int32)


def balance_step(bias: jax.Array, option: jax.Array, rate: float) -> jax.Array:
    """Dual ascent on the usage target: b_w <- b_w + rate (1/K - share of the envs running w),
    centred (only differences of logits matter). bias [K], option [N] -> [K]."""
    k = bias.shape[0]
    usage = jnp.mean(jax.nn.one_hot(option, k), axis=0)
    new = bias + rate * (1.0 / k - usage)
    return new - jnp.mean(new)


def adjustment_step(
    bias: jax.Array, marginal: jax.Array, rate: float, strength: float
) -> jax.Array:
    """Logit adjustment by the unadjusted option policy's running marginal:
    p <- (1 - rate) p + rate marginal, b = -strength (log p - mean log p).

    p is not stored: b holds it, p = softmax(-b / strength) (b is a centred log of a
    distribution). The marginal is softmax(Q_Omega / T) averaged over the envs' states, without
    b, so b answers the values' preferences only and cannot feed back on itself: where one option
    leads by the same margin at every state, strength 1 cancels the lead exactly, whatever its
    size. bias [K], marginal [K] -> [K].
    """
    p = (1.0 - rate) * jax.nn.softmax(-bias / strength) + rate * marginal
    log_p = jnp.log(jnp.maximum(p, 1e-30))
    return -strength * (log_p - jnp.mean(log_p))


def sample_termination(key: jax.Array, beta: jax.Array, option: jax.Array) -> jax.Array:
    """Ends the active option with probability beta_w(s'). beta [N, K], option [N] -> [N] bool."""
    beta_w = jnp.take_along_axis(beta, option[:, None], axis=1)[:, 0]
    return jax.random.uniform(key, beta_w.shape) < beta_w


def deterministic_termination(beta: jax.Array, option: jax.Array) -> jax.Array:
    """Ends the active option where beta_w(s') > 0.5: the deterministic counterpart of sampling.
    beta [N, K], option [N] -> [N] bool."""
    return jnp.take_along_axis(beta, option[:, None], axis=1)[:, 0] > 0.5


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


def assigner_features(
    stats: Any, obs: jax.Array, action: jax.Array, assigner_input: str
) -> jax.Array:
    """The assigner's input x: normalise([s, a]), or normalise(s) with `assigner_input=state`
    (the running statistics cover [s, a]; s is their leading part)."""
    x = obs if assigner_input == "state" else jnp.concatenate([obs, action], axis=-1)
    return normalization.normalize(stats, x)


def dec_options(assigner_params: Any, assigner: Assigner, x: jax.Array, nu: float) -> jax.Array:
    """argmax_w q(w | s, a): the cluster of each normalised [s, a]. x [B, D] -> [B] int32."""
    z, centres = assigner.apply(assigner_params, x, method=Assigner.encode)
    return jnp.argmax(clustering.soft_assignment(z, centres, nu), axis=-1).astype(jnp.int32)


def training_options(executed: jax.Array, dec: jax.Array, use_dec: jax.Array) -> jax.Array:
    """The option each tuple trains: its DEC cluster once the assigner is ready, else the executed.

    `option_assignment=executed` passes use_dec=False always.
    """
    return jnp.where(use_dec, dec, executed)
