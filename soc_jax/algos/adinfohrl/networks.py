"""AdInfoHRL's networks: O deterministic option actors mu_o(s), TD3's twin critics Q_i(s, a) and
the option network p(o | s, a), each with two ReLU hidden layers."""

from __future__ import annotations

import dataclasses
import functools

import flax.linen as nn
import flax.struct
import jax
import jax.numpy as jnp
import optax

from soc_jax.algos.adinfohrl import routing

# Flax's name for the stack of members that `nn.vmap(MLP2)` creates in OptionActors and
# TwinCritic: each leaf below it has the member index as its first axis.
_STACK = "VmapMLP2_0"


def member_params(params: dict, index) -> dict:
    """The parameters of member `index` of an `nn.vmap` stack of MLP2s, as MLP2 takes them."""
    return {"params": jax.tree.map(lambda p: p[index], params["params"][_STACK])}


def _symmetric_uniform(key: jax.Array, shape, dtype=jnp.float32, *, scale: float) -> jax.Array:
    return jax.random.uniform(key, shape, dtype, -scale, scale)


class MLP2(nn.Module):
    """Two ReLU layers of their own widths (the paper's 400-300), then a linear output.

    output_init_scale 0 keeps Flax's LeCun-normal kernels everywhere; > 0 is the reference
    code's initialisation: Glorot-uniform hidden kernels and U(-scale, scale) output kernels."""

    hidden: tuple[int, int]
    output_size: int
    output_init_scale: float = 0.0

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        scale = self.output_init_scale
        hidden_init = (
            nn.initializers.glorot_uniform() if scale > 0 else nn.initializers.lecun_normal()
        )
        output_init = (
            functools.partial(_symmetric_uniform, scale=scale)
            if scale > 0
            else nn.initializers.lecun_normal()
        )
        for width in self.hidden:
            x = nn.relu(nn.Dense(width, kernel_init=hidden_init)(x))
        return nn.Dense(self.output_size, kernel_init=output_init)(x)


class OptionActors(nn.Module):
    """mu_o(s) in [-1, 1]^A for every option, each its own network: s [..., S] -> [..., K, A]."""

    num_options: int
    action_size: int
    hidden: tuple[int, int]
    output_init_scale: float = 0.0

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        actors = nn.vmap(
            MLP2,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=None,
            out_axes=-2,
            axis_size=self.num_options,
        )
        return jnp.tanh(actors(self.hidden, self.action_size, self.output_init_scale)(obs))


class TwinCritic(nn.Module):
    """(Q_1, Q_2)(s, a): s [..., S], a [..., A] -> [2, ...]."""

    hidden: tuple[int, int]
    output_init_scale: float = 0.0

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        critics = nn.vmap(
            MLP2,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=None,
            out_axes=0,
            axis_size=2,
        )
        return critics(self.hidden, 1, self.output_init_scale)(
            jnp.concatenate([obs, action], axis=-1)
        )[..., 0]


class OptionNetwork(nn.Module):
    """Logits of p(o | s, a): x = [s, a] [..., S + A] -> [..., K]."""

    num_options: int
    hidden: tuple[int, int]
    output_init_scale: float = 0.0

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        return MLP2(self.hidden, self.num_options, self.output_init_scale)(x)


@flax.struct.dataclass
class AdInfoHRLParams:
    actor: dict
    critic: dict
    option: dict


@dataclasses.dataclass(frozen=True)
class AdInfoHRLNets:
    """The static half of a run: modules, one Adam per network, and sizes."""

    actor: OptionActors
    critic: TwinCritic
    option: OptionNetwork
    actor_tx: optax.GradientTransformation
    critic_tx: optax.GradientTransformation
    option_tx: optax.GradientTransformation
    observation_size: int
    action_size: int
    num_options: int

    def init(self, key: jax.Array) -> AdInfoHRLParams:
        k_actor, k_critic, k_option = jax.random.split(key, 3)
        obs = jnp.zeros((1, self.observation_size))
        action = jnp.zeros((1, self.action_size))
        return AdInfoHRLParams(
            actor=self.actor.init(k_actor, obs),
            critic=self.critic.init(k_critic, obs, action),
            option=self.option.init(k_option, jnp.concatenate([obs, action], axis=-1)),
        )

    def first_critic(self, critic_params: dict, obs: jax.Array, action: jax.Array) -> jax.Array:
        """Q_1(s, a) alone, for the gating and the actor's gradient, which read only Q_1: half
        the work of the twin. s [..., S], a [..., A] -> [...]."""
        q1 = MLP2(self.critic.hidden, 1, self.critic.output_init_scale)
        sa = jnp.concatenate([obs, action], axis=-1)
        return q1.apply(member_params(critic_params, 0), sa)[..., 0]

    def assigned_actions(
        self, actor_params: dict, obs: jax.Array, option: jax.Array, tile: int | None = None
    ) -> jax.Array:
        """mu_{o_i}(s_i) [B, A]: each row through its own option's actor only (`routing`), the
        same as picking row i's option from all K actors' outputs. s [B, S], option [B]."""
        actor = MLP2(self.actor.hidden, self.action_size, self.actor.output_init_scale)
        stacked = actor_params["params"][_STACK]
        out = routing.routed_apply(
            lambda p, rows: actor.apply({"params": p}, rows), stacked, obs, option, tile
        )
        return jnp.tanh(out)


def make_nets(
    num_options: int,
    observation_size: int,
    action_size: int,
    hidden: tuple[int, int],
    actor_lr: float,
    critic_lr: float,
    option_lr: float,
    output_init_scale: float = 0.0,
) -> AdInfoHRLNets:
    return AdInfoHRLNets(
        actor=OptionActors(num_options, action_size, hidden, output_init_scale),
        critic=TwinCritic(hidden, output_init_scale),
        option=OptionNetwork(num_options, hidden, output_init_scale),
        actor_tx=optax.adam(actor_lr),
        critic_tx=optax.adam(critic_lr),
        option_tx=optax.adam(option_lr),
        observation_size=observation_size,
        action_size=action_size,
        num_options=num_options,
    )
