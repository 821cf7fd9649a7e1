"""SOC's flax modules (K-headed policy, termination, DEC assigner) and
`make_agent` (a run's static half)."""

from __future__ import annotations

import dataclasses
import math

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from soc_jax.algos.soc import variants
from soc_jax.algos.soc.types import Params
from soc_jax.config import Config
from soc_jax.networks import MLP, CriticEnsemble


class OptionPolicy(nn.Module):
    """pi(a | s, w) for all K options in one pass: s -> (mu, log_std), each [..., K, A]."""

    num_options: int
    action_size: int
    hidden_size: int
    log_std_min: float
    log_std_max: float

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        out = MLP(self.hidden_size, 2 * self.num_options * self.action_size)(obs)
        out = out.reshape(obs.shape[:-1] + (self.num_options, 2 * self.action_size))
        mu, log_std = jnp.split(out, 2, axis=-1)
        return mu, jnp.clip(log_std, self.log_std_min, self.log_std_max)


class Termination(nn.Module):
    """beta(s) = sigmoid(MLP(s)) in (0, 1)^K."""

    num_options: int
    hidden_size: int

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return jax.nn.sigmoid(MLP(self.hidden_size, self.num_options)(obs))


class Assigner(nn.Module):
    """Deep Embedded Clustering: encoder x -> z, decoder z -> xhat, trainable centres u [K, d]."""

    input_size: int
    latent_dim: int
    hidden_size: int
    num_options: int

    def setup(self) -> None:
        self.encoder = MLP(self.hidden_size, self.latent_dim)
        self.decoder = MLP(self.hidden_size, self.input_size)
        self.centres = self.param(
            "centres", nn.initializers.normal(1.0), (self.num_options, self.latent_dim)
        )

    def __call__(self, x: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Returns (z, xhat, centres)."""
        z = self.encoder(x)
        return z, self.decoder(z), self.centres

    def encode(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Returns (z, centres) without running the decoder."""
        return self.encoder(x), self.centres


@dataclasses.dataclass(frozen=True)
class Agent:
    """Static half of a run: modules, optimizers and sizes. Bound with functools.partial."""

    policy: OptionPolicy
    critic: CriticEnsemble
    termination: Termination
    assigner: Assigner
    balances_usage: bool  # option_usage_balance > 0: Params.option_bias exists
    variants: variants.Variants  # the option variants the config chose
    tx: optax.GradientTransformation
    assigner_tx: optax.GradientTransformation
    observation_size: int
    action_size: int
    num_options: int

    @property
    def has_options(self) -> bool:
        return has_options(self.num_options)


def has_options(num_options: int) -> bool:
    """False at K = 1, where the option machinery is inert and SOC is SAC: the next option is
    always option 0, so V_Omega = Q_Omega, beta has no effect, and one cluster takes every tuple.
    Every K = 1 shortcut (no termination head, option choice or assigner) reads this, through
    `Agent.has_options` once the agent exists."""
    return num_options > 1


def make_agent(cfg: Config, observation_size: int, action_size: int) -> Agent:
    k, h = cfg.num_options, cfg.algo_section.hidden_size
    # With one option nothing reads beta: no gradient, no optimizer state, no update; the params
    # stay so that the checkpoint layout does not depend on K.
    beta_tx = optax.adam(cfg.algo_section.termination_lr) if has_options(k) else optax.set_to_zero()
    balanced = cfg.algo_section.option_usage_balance > 0 and has_options(k)
    groups = {
        "policy": optax.adam(cfg.algo_section.policy_lr),
        "critic": optax.adam(cfg.algo_section.critic_lr),
        "termination": beta_tx,
        "log_alpha": optax.adam(cfg.algo_section.alpha_lr),
        # A dual variable: moved by the usage it sees while acting, never by a gradient.
        **({"option_bias": optax.set_to_zero()} if balanced else {}),
    }
    tx = optax.multi_transform(groups, _group_labels)
    return Agent(
        policy=OptionPolicy(k, action_size, h, cfg.log_std_min, cfg.log_std_max),
        critic=CriticEnsemble(k, h),
        termination=Termination(k, h),
        assigner=Assigner(
            observation_size + (0 if cfg.algo_section.assigner_input == "state" else action_size),
            cfg.algo_section.latent_dim,
            cfg.algo_section.assigner_hidden,
            k,
        ),
        balances_usage=balanced,
        variants=variants.from_section(cfg.algo_section, has_options(k)),
        tx=tx,
        assigner_tx=optax.adam(cfg.algo_section.assigner_lr),
        observation_size=observation_size,
        action_size=action_size,
        num_options=k,
    )


def _group_labels(params: Params) -> Params:
    """Each leaf labelled with its group's name, for optax.multi_transform's per-group rates."""
    return Params(
        **{
            name: jax.tree.map(lambda _, n=name: n, getattr(params, name))
            for name in (
                "policy",
                "critic",
                "termination",
                "log_alpha",
                "option_bias",
            )
        }
    )


def init_params(agent: Agent, key: jax.Array, init_alpha: float) -> tuple[Params, dict]:
    """Fresh main params and assigner params."""
    k_pi, k_q, k_beta, k_dec = jax.random.split(key, 4)
    obs = jnp.zeros((1, agent.observation_size))
    act = jnp.zeros((1, agent.action_size))
    params = Params(
        policy=agent.policy.init(k_pi, obs),
        critic=agent.critic.init(k_q, obs, act),
        termination=agent.termination.init(k_beta, obs),
        log_alpha=jnp.full((agent.num_options,), math.log(init_alpha), jnp.float32),
        option_bias=jnp.zeros(agent.num_options, jnp.float32) if agent.balances_usage else None,
    )
    assigner = agent.assigner.init(k_dec, jnp.zeros((1, agent.assigner.input_size)))
    return params, assigner
