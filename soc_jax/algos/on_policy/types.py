"""The containers of option-critic and PPOC. Every leaf is an array: jittable, vmappable,
checkpointable."""

from __future__ import annotations

from typing import Any, NamedTuple

import flax.struct
import jax
import optax

from soc_jax.algos.on_policy.networks import OptionCriticParams
from soc_jax.types import Counters, RunningStats


class RolloutStep(NamedTuple):
    """One env-batch step of a rollout, leading [N] (stacked: [T, N])."""

    obs: jax.Array  # [N, O] s_t
    option: jax.Array  # [N] int32, the option that acted at s_t
    prev_option: jax.Array  # [N] int32, the option active before s_t
    episode_start: jax.Array  # [N] 1.0 where s_t starts an episode (prev_option is no option)
    new_option: jax.Array  # [N] 1.0 where option was chosen at s_t (episode start or termination)
    pre_tanh: jax.Array  # [N, A] the Gaussian sample u, a_t = tanh(u)
    reward: jax.Array  # [N]
    terminal: jax.Array  # [N] 1.0 at a true termination only
    episode_end: jax.Array  # [N] 1.0 where the episode ended at s' (termination, time limit, reset)
    next_obs: jax.Array  # [N, O] s', before any auto-reset


@flax.struct.dataclass
class OptionCriticState:
    """Everything that changes during training; it is the checkpoint. Leading axis = seeds."""

    params: OptionCriticParams  # PPOCParams for PPOC
    # Hard copy every `target_every` updates: U's Q_Omega and beta. None for PPOC, which has none.
    target: OptionCriticParams | None
    opt: optax.OptState
    stats: RunningStats  # of the observations
    env: Any  # envs.EnvState, leading [num_envs]
    option: jax.Array  # [num_envs] int32, the active option
    episode_start: jax.Array  # [num_envs] bool, the next obs starts an episode
    option_steps: jax.Array  # [num_envs] int32, steps the active option has run
    episode_return: jax.Array  # [num_envs]
    key: jax.Array
    counters: Counters
