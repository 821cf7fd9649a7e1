"""What SOC adds to the shared option choice: the temperature of pi_Omega, fixed or learned, and
the updates of the usage bias on its logits (dual ascent, or logit adjustment)."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp


def temperature(params: Any, fixed: float) -> jax.Array | float:
    """T of pi_Omega: the learned one where it exists (target_option_entropy > 0), else the
    configured `option_temperature`."""
    if params.log_option_temperature is None:
        return fixed
    return jnp.exp(params.log_option_temperature)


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
