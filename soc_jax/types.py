"""Containers every algorithm shares. Every leaf is an array, so all of it can be jitted, vmapped
and checkpointed."""

from __future__ import annotations

from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp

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
class ActingParts:
    """The part of a training state that acting and evaluation read: no buffer, optimiser or
    envs, so a trained policy loads without the replay buffer. Leading axis = seeds where
    restored."""

    params: Any  # the algorithm's parameters
    stats: RunningStats
    assigner: Any = None  # SOC's AssignerState, for the DEC cluster figures of an evaluation only
