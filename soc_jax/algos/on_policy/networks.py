"""The networks of option-critic and PPOC: per-option Gaussian policies on [s, one-hot w], the
option-value critic Q_Omega(s, .) and the termination heads beta(s, .), each with 2 tanh hidden
layers. PPOC adds its policy over options (`soc_jax/algos/ppoc/networks.py`)."""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import optax

from soc_jax.config import Config
from soc_jax.networks import MLP


class OptionPolicies(nn.Module):
    """pi(a | s, w) for every option: s [..., O] -> (mu, log_std), each [..., K, A]. The option
    enters as a one-hot beside the state, so all options share one network."""

    num_options: int
    action_size: int
    hidden_size: int
    log_std_min: float
    log_std_max: float

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        k = self.num_options
        per_option = jnp.broadcast_to(obs[..., None, :], obs.shape[:-1] + (k, obs.shape[-1]))
        one_hot = jnp.broadcast_to(jnp.eye(k, dtype=obs.dtype), obs.shape[:-1] + (k, k))
        x = jnp.concatenate([per_option, one_hot], axis=-1)
        out = MLP(self.hidden_size, 2 * self.action_size, activation=nn.tanh)(x)
        mu, log_std = jnp.split(out, 2, axis=-1)
        return mu, jnp.clip(log_std, self.log_std_min, self.log_std_max)


class OptionValues(nn.Module):
    """Q_Omega(s, .): s [..., O] -> [..., K]."""

    num_options: int
    hidden_size: int

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return MLP(self.hidden_size, self.num_options, activation=nn.tanh)(obs)


class Terminations(nn.Module):
    """beta(s, .) = sigmoid(MLP(s)): s [..., O] -> [..., K] in (0, 1)."""

    num_options: int
    hidden_size: int

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return jax.nn.sigmoid(MLP(self.hidden_size, self.num_options, activation=nn.tanh)(obs))


@flax.struct.dataclass
class OptionCriticParams:
    policy: dict
    option_value: dict
    termination: dict


@dataclasses.dataclass(frozen=True)
class OptionCriticNets:
    """The static half of a run: modules, optimizer and sizes. Bound with functools.partial."""

    policy: OptionPolicies
    option_value: OptionValues
    termination: Terminations
    tx: optax.GradientTransformation
    observation_size: int
    action_size: int
    num_options: int

    def init(self, key: jax.Array) -> OptionCriticParams:
        k_pi, k_q, k_beta = jax.random.split(key, 3)
        obs = jnp.zeros((1, self.observation_size))
        return OptionCriticParams(
            policy=self.policy.init(k_pi, obs),
            option_value=self.option_value.init(k_q, obs),
            termination=self.termination.init(k_beta, obs),
        )

    def apply(self, params: OptionCriticParams, x: jax.Array):
        """(Q_Omega [..., K], beta [..., K], mu [..., K, A], log_std [..., K, A]) at inputs x."""
        mu, log_std = self.policy.apply(params.policy, x)
        q = self.option_value.apply(params.option_value, x)
        return q, self.termination.apply(params.termination, x), mu, log_std


def make_nets(
    num_options: int,
    observation_size: int,
    action_size: int,
    hidden_size: int,
    log_std_bounds: tuple[float, float],
    learning_rate: float,
    max_grad_norm: float,
) -> OptionCriticNets:
    """One Adam over all networks after a global-norm clip of the summed loss's gradient."""
    k, h = num_options, hidden_size
    return OptionCriticNets(
        policy=OptionPolicies(k, action_size, h, *log_std_bounds),
        option_value=OptionValues(k, h),
        termination=Terminations(k, h),
        tx=optax.chain(optax.clip_by_global_norm(max_grad_norm), optax.adam(learning_rate)),
        observation_size=observation_size,
        action_size=action_size,
        num_options=k,
    )


def nets_from_config(cfg: Config, observation_size: int, action_size: int) -> OptionCriticNets:
    section = cfg.algo_section
    return make_nets(
        cfg.num_options,
        observation_size,
        action_size,
        section.hidden_size,
        (cfg.log_std_min, cfg.log_std_max),
        section.learning_rate,
        section.max_grad_norm,
    )
