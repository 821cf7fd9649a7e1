"""The network pieces and distributions the algorithms share: the MLP, a K-headed twin-critic
ensemble, the tanh-Gaussian, and the symmetric KL between diagonal Gaussians."""

from __future__ import annotations

import math
from collections.abc import Callable

import flax.linen as nn
import jax
import jax.numpy as jnp

NUM_CRITICS = 2


class MLP(nn.Module):
    """Two hidden layers (ReLU unless `activation` says otherwise), then a linear output."""

    hidden_size: int
    output_size: int
    num_layers: int = 2
    activation: Callable[[jax.Array], jax.Array] = nn.relu

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for _ in range(self.num_layers):
            x = self.activation(nn.Dense(self.hidden_size)(x))
        return nn.Dense(self.output_size)(x)


class _CriticMember(nn.Module):
    num_options: int
    hidden_size: int

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        return MLP(self.hidden_size, self.num_options)(jnp.concatenate([obs, action], axis=-1))


class CriticEnsemble(nn.Module):
    """Q_i(s, a) -> R^K for i = 1..NUM_CRITICS; output [NUM_CRITICS, ..., K]."""

    num_options: int
    hidden_size: int

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        ensemble = nn.vmap(
            _CriticMember,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=None,
            out_axes=0,
            axis_size=NUM_CRITICS,
        )
        return ensemble(self.num_options, self.hidden_size)(obs, action)


def tanh_gaussian_log_prob(pre_tanh: jax.Array, mu: jax.Array, log_std: jax.Array) -> jax.Array:
    """log pi(tanh(u)) for u ~ N(mu, std), with the change-of-variables term; sums the last axis."""
    z = (pre_tanh - mu) / jnp.exp(log_std)
    gaussian = -0.5 * z**2 - log_std - 0.5 * math.log(2 * math.pi)
    # log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), stable for large |u|.
    log_det = 2.0 * (math.log(2.0) - pre_tanh - jax.nn.softplus(-2.0 * pre_tanh))
    return jnp.sum(gaussian - log_det, axis=-1)


def sample_tanh_gaussian(
    key: jax.Array, mu: jax.Array, log_std: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Reparameterised sample a = tanh(mu + std * eps) and its log-prob (paper eq 14)."""
    pre_tanh = mu + jnp.exp(log_std) * jax.random.normal(key, mu.shape)
    return jnp.tanh(pre_tanh), tanh_gaussian_log_prob(pre_tanh, mu, log_std)


def gaussian_sym_kl(
    mu1: jax.Array, log_std1: jax.Array, mu2: jax.Array, log_std2: jax.Array
) -> jax.Array:
    """KL(N1||N2) + KL(N2||N1) of diagonal Gaussians, summed over the last axis (closed form)."""
    var1, var2 = jnp.exp(2 * log_std1), jnp.exp(2 * log_std2)
    diff2 = (mu1 - mu2) ** 2
    # The log-ratio terms cancel in the symmetric sum.
    return jnp.sum(0.5 * ((var1 + diff2) / var2 + (var2 + diff2) / var1) - 1.0, axis=-1)
