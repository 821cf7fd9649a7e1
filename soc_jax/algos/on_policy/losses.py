"""What the targets and losses of option-critic and PPOC share: the bootstrap U of arriving at s'
with an option, and the entropy estimate of a tanh-Gaussian policy at its own sample."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from soc_jax import options
from soc_jax.networks import tanh_gaussian_log_prob


def option_bootstrap(
    q_next: jax.Array, beta_next: jax.Array, option: jax.Array, v_next: jax.Array | None = None
) -> jax.Array:
    """U(s', w) = (1 - beta_w(s')) Q_Omega(s', w) + beta_w(s') V_Omega(s'): the value of arriving
    at s' with option w, which goes on unless it terminates, and then a new one is chosen, worth
    V_Omega(s') = `v_next` [...], by default max_v Q_Omega(s', v) (the greedy choice).
    q_next, beta_next [..., K], option [...] -> [...]."""
    beta_w = options.active(beta_next, option)
    v = jnp.max(q_next, axis=-1) if v_next is None else v_next
    return (1.0 - beta_w) * options.active(q_next, option) + beta_w * v


def tanh_gaussian_entropy(pre_tanh: jax.Array, mu: jax.Array, log_std: jax.Array) -> jax.Array:
    """One-sample estimate -log pi(a) of the entropy of the tanh-Gaussian policy at its sample
    u = pre_tanh, reparameterised (u = mu + std * noise, the noise held fixed) so that its
    gradient reaches mu and std. The tanh's log-det makes a saturating action cost entropy: the
    pre-tanh Gaussian's entropy would reward an ever wider std. [..., A] -> [...]."""
    noise = jax.lax.stop_gradient((pre_tanh - mu) / jnp.exp(log_std))
    return -tanh_gaussian_log_prob(mu + jnp.exp(log_std) * noise, mu, log_std)
