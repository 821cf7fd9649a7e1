"""The state container every env in the suite returns. Containers only."""

from __future__ import annotations

from typing import Any

import flax.struct
import jax


@flax.struct.dataclass
class EnvState:
    """A batch of envs after `reset` or `step`; every leaf has leading axis [num_envs].

    At most one of `terminated`, `truncated` and `nonfinite` is 1, except that a non-finite step
    that is also the episode's last step sets both `truncated` and `nonfinite`. Any of them ends
    the episode, and the env has already been auto-reset: `obs` is then the new episode's first obs.
    """

    inner: Any  # the wrapped env's own state: a Brax `State`, or a probe env's arrays
    obs: jax.Array  # [N, O] float32, the obs to act on now
    next_obs: jax.Array  # [N, O] float32, s' the last step reached, before any auto-reset
    reward: jax.Array  # [N] float32, r of the last step (0 after reset)
    terminated: jax.Array  # [N] float32 in {0, 1}, a true termination; never the time limit
    truncated: jax.Array  # [N] float32 in {0, 1}, the episode_length-th step, not terminated
    nonfinite: jax.Array  # [N] float32 in {0, 1}, the physics went non-finite and the env was reset
    episode_step: jax.Array  # [N] int32, steps taken in the current episode (0 right after a reset)
