"""Containers only. Every leaf is an array, so all of it can be jitted, vmapped and checkpointed."""

from __future__ import annotations

from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax

Metrics = dict[str, jax.Array]


class Transition(NamedTuple):
    """One stored step, leading [B] (or [capacity] inside the buffer)."""

    obs: jax.Array  # [B, O] s_t
    option: jax.Array  # [B] int32, the option that acted at s_t
    action: jax.Array  # [B, A] a_t
    reward: jax.Array  # [B] r_t
    terminal: jax.Array  # [B] 1.0 only at a true termination (never at a time-limit truncation)
    truncated: jax.Array  # [B] 1.0 where the time limit ended the episode
    next_obs: jax.Array  # [B, O] s_{t+1}, reached before any auto-reset


@flax.struct.dataclass
class BufferState:
    """A preallocated ring buffer of transitions."""

    data: Transition  # leaves [capacity, ...]
    position: jax.Array  # [] int32, next slot to write
    size: jax.Array  # [] int32, filled slots


@flax.struct.dataclass
class RunningStats:
    """Running mean and variance (Chan et al. parallel update) of x = [s, a]."""

    count: jax.Array  # []
    mean: jax.Array  # [O + A]
    m2: jax.Array  # [O + A], sum of squared deviations


@flax.struct.dataclass
class Params:
    """What the main optimizer updates, in one gradient step."""

    policy: Any  # pi(a | s, w), all K options in one module
    critic: Any  # Q_i(s, a) -> R^K, two-member ensemble (leading axis 2)
    termination: Any  # beta(s) in (0, 1)^K
    log_alpha: jax.Array  # [K], one temperature per option
    # Q_Omega(s) -> R^K, the learned inter-option value (`option_value_estimator=learned`); None
    # otherwise, so that runs without it keep the checkpoint layout they had before it existed.
    option_value: Any = None
    # [] log T of pi_Omega, only where it is learned (target_option_entropy > 0): None otherwise,
    # so that checkpoints without it still restore.
    log_option_temperature: Any = None
    # [K] bias on pi_Omega's logits, a dual variable of the usage target (option_usage_balance
    # > 0 only; the optimizer leaves it alone, acting moves it).
    option_bias: Any = None


@flax.struct.dataclass
class AssignerState:
    """The DEC option assigner: trained on its own schedule and data, so it owns its optimizer."""

    params: Any  # encoder, decoder and centres u [K, d]
    opt: optax.OptState
    updates: jax.Array  # [] int32, assigner minibatch updates so far
    ready: jax.Array  # [] bool, pre-trained and centres seeded by k-means


@flax.struct.dataclass
class DeliberationState:
    """The learned deliberation cost (`target_option_duration` > 0) and its advantage scale.
    xi, acting_beta and acting_weight are [K], one per option, with `option_duration_scope=each`."""

    xi: jax.Array  # [] >= 0 (or [K] of any sign), in units of the advantage's running std
    adv_sq: jax.Array  # [] running (EMA) mean of the squared termination advantage
    adv_weight: jax.Array  # [] the EMA's total weight, so adv_sq / adv_weight is unbiased
    # [] running (EMA) mean of the acting option's beta(s') over the envs' live steps, and its
    # weight: the end probability of the options the agent runs now, which xi is tuned on.
    acting_beta: jax.Array
    acting_weight: jax.Array


@flax.struct.dataclass
class Counters:
    step: jax.Array  # [] int32, gradient updates attempted
    env_steps: jax.Array  # [] int32, transitions collected (per seed)
    nonfinite_updates: jax.Array  # [] int32, updates skipped because something was not finite
    consecutive_nonfinite: jax.Array  # [] int32
    nonfinite_env_resets: jax.Array  # [] int32

    @classmethod
    def zeros(cls) -> Counters:
        return cls(*(jnp.zeros((), jnp.int32) for _ in range(5)))


@flax.struct.dataclass
class SOCState:
    """Everything that changes during training; it is the checkpoint. Leading axis = seeds."""

    params: Params
    target_critic: Any
    opt: optax.OptState
    assigner: AssignerState
    buffer: BufferState
    stats: RunningStats
    env: Any  # envs.EnvState, leading [num_envs]
    option: jax.Array  # [num_envs] int32, the active option
    option_steps: jax.Array  # [num_envs] int32, steps the active option has run
    episode_return: jax.Array  # [num_envs], return of the running episode
    key: jax.Array  # typed key; the only stored key
    counters: Counters
    # Present only with the features that need them (None keeps older checkpoints restorable).
    target_option_value: Any = None  # Polyak copy of params.option_value
    deliberation: DeliberationState | None = None


@flax.struct.dataclass
class ActingParts:
    """The part of an `SOCState` that acting and evaluation read: no buffer, optimiser or envs,
    so a trained policy loads without the replay buffer. Leading axis = seeds where restored."""

    params: Params
    stats: RunningStats
    assigner: AssignerState | None = None  # for the DEC cluster figures of an evaluation only
