"""What SOC adds to the shared option choice: the updates of the usage bias on pi_Omega's logits
(dual ascent, or Sinkhorn potentials)."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def balance_step(bias: jax.Array, option: jax.Array, rate: float) -> jax.Array:
    """Dual ascent on the usage target: b_w <- b_w + rate (1/K - share of the envs running w),
    centred (only differences of logits matter). bias [K], option [N] -> [K]."""
    k = bias.shape[0]
    usage = jnp.mean(jax.nn.one_hot(option, k), axis=0)
    new = bias + rate * (1.0 / k - usage)
    return new - jnp.mean(new)


# Sinkhorn iterations of `balancing_potentials`: at a halfcheetah checkpoint (80k steps, 3 seeds,
# 2000 evaluation states each, leads of up to 55 temperatures) 10 put every argmax share within
# 0.02 of 1/K, where one step (the logit adjustment) left shares of 0.01-0.55.
SINKHORN_ITERATIONS = 20


def balancing_potentials(logits: jax.Array, iterations: int = SINKHORN_ITERATIONS) -> jax.Array:
    """g [K], centred, such that softmax(logits + g) over the rows [N, K] gives every option an
    equal share, N/K, of the soft assignments: Sinkhorn-Knopp in logs.

    The first column step is logit adjustment, b = -log mean softmax(logits); the rest remove
    what that leaves where a lead differs from state to state (an option that leads everywhere
    but by less at some states is then the argmax at exactly those). g is a function of the
    values alone, not of the usage it causes, so it cannot wind up as dual ascent does.
    """
    n, k = logits.shape
    log_share = jnp.log(n / k)

    def column_step(g: jax.Array, _: None) -> tuple[jax.Array, None]:
        log_p = jax.nn.log_softmax(logits + g, axis=-1)
        return g - (jax.nn.logsumexp(log_p, axis=0) - log_share), None

    g = jax.lax.scan(column_step, jnp.zeros(k, logits.dtype), None, length=iterations)[0]
    return g - jnp.mean(g)


def sinkhorn_step(bias: jax.Array, logits: jax.Array, rate: float) -> jax.Array:
    """b <- (1 - rate) b + rate g, g the `balancing_potentials` of the envs' current logits
    Q_Omega / T (without b) [N, K]: a running mean over visited states. bias [K] -> [K]."""
    return (1.0 - rate) * bias + rate * balancing_potentials(logits)
