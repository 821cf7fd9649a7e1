"""Batches a single-env core; adds the time limit, fresh-state auto-resets and a non-finite guard.

Brax's own `EpisodeWrapper` + `AutoResetWrapper` are not used: the latter resets to the episode's
cached first state, so every episode of an env after the first would start from the same state.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any, Protocol

import jax
import jax.numpy as jnp

from envs.types import EnvState


class Core(Protocol):
    """One unbatched env: its dynamics and reward, with no time limit and no resets."""

    def reset(self, key: jax.Array) -> tuple[Any, jax.Array]:
        """Draws an initial state; returns (inner state, obs [O])."""
        ...

    def step(self, inner: Any, action: jax.Array) -> tuple[Any, jax.Array, jax.Array, jax.Array]:
        """Advances one step; returns (inner state, obs [O], reward [], done [] in {0, 1})."""
        ...


class WrappedEnvSizes:
    """`observation_size` and `action_size` of a core that holds a physics env as `self.env`
    (Brax's, Playground's). The obs size comes from a traced reset: their own properties run an
    eager reset, which is slow on MJX."""

    env: Any

    @property
    def observation_size(self) -> int:
        return int(jax.eval_shape(self.env.reset, jax.random.key(0)).obs.shape[-1])

    @property
    def action_size(self) -> int:
        return int(self.env.action_size)


@dataclasses.dataclass(frozen=True, eq=False)  # identity hash, so an Env is a valid static arg
class Env:
    """A batch of `num_envs` copies of `core` with episodes of at most `episode_length` steps.

    `reset` and `step` are pure functions of their arguments: jittable, and vmappable over a
    leading seed axis of the key and state.
    """

    name: str
    backend: str
    observation_size: int
    action_size: int
    episode_length: int
    num_envs: int
    core: Core

    def reset(self, key: jax.Array) -> EnvState:
        """Starts every env of the batch from its own random initial state.

        Args:
            key: one typed key, split across the batch.

        Returns:
            The state with `obs == next_obs`, zero reward and flags, and `episode_step == 0`.
        """
        inner, obs = self._reset_batch(key)
        zeros = jnp.zeros(self.num_envs, jnp.float32)
        return EnvState(
            inner=inner,
            obs=obs,
            next_obs=jnp.copy(obs),  # a separate buffer, so the state can be donated
            reward=zeros,
            terminated=jnp.copy(zeros),
            truncated=jnp.copy(zeros),
            nonfinite=jnp.copy(zeros),
            episode_step=jnp.zeros(self.num_envs, jnp.int32),
        )

    def step(self, state: EnvState, action: jax.Array, key: jax.Array) -> EnvState:
        """Steps every env, then resets the ones whose episode ended to fresh initial states.

        Args:
            state: the current batch.
            action: [num_envs, action_size]; clipped to [-1, 1].
            key: one typed key, used only for the auto-resets.

        Returns:
            The next state; see `EnvState` for what each field holds after an episode ends.
        """
        action = jnp.clip(action, -1.0, 1.0).astype(jnp.float32)
        inner, next_obs, reward, done = jax.vmap(self.core.step)(state.inner, action)
        next_obs = next_obs.astype(jnp.float32)
        reward = reward.astype(jnp.float32)
        finite = _rows_finite((next_obs, reward, inner))  # [N]
        # A done bit computed from NaNs is meaningless (NaN comparisons make hopper "unhealthy").
        terminated = (done > 0) & finite
        episode_step = state.episode_step + 1
        truncated = (episode_step >= self.episode_length) & ~terminated
        ended = terminated | truncated | ~finite  # [N]
        # Nothing non-finite leaves the env: s' falls back to the obs the step started from.
        next_obs = jnp.where(finite[:, None], next_obs, state.obs)
        reward = jnp.where(finite, reward, 0.0)
        # Fresh states for the whole batch, kept where an episode ended. A `lax.cond` on any(ended)
        # would save nothing under the trainer's seed vmap (it becomes a select of both branches),
        # and a key passed through a vmapped cond trips `jax.debug_key_reuse`.
        fresh_inner, fresh_obs = self._reset_batch(key)
        return EnvState(
            inner=_select(ended, fresh_inner, inner),
            obs=_select(ended, fresh_obs, next_obs),
            next_obs=next_obs,
            reward=reward,
            terminated=terminated.astype(jnp.float32),
            truncated=truncated.astype(jnp.float32),
            nonfinite=(~finite).astype(jnp.float32),
            episode_step=jnp.where(ended, 0, episode_step),
        )

    @functools.cached_property
    def _reset_batch(self) -> Callable[[jax.Array], tuple[Any, jax.Array]]:
        """Resets the whole batch. Jitted once per Env, so that `reset` and the auto-reset in `step`
        share one trace and one lowered function: that cuts an MJX rollout's compile time."""

        def reset_batch(key: jax.Array) -> tuple[Any, jax.Array]:
            inner, obs = jax.vmap(self.core.reset)(jax.random.split(key, self.num_envs))
            return inner, obs.astype(jnp.float32)

        return jax.jit(reset_batch)


def _rows_finite(tree: Any) -> jax.Array:
    """[N] bool: every floating-point leaf of `tree` is finite in row n."""
    leaves = [x for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
    rows = [jnp.isfinite(x.reshape(x.shape[0], -1)).all(axis=1) for x in leaves]
    return jnp.stack(rows).all(axis=0)


def _select(mask: jax.Array, on_true: Any, on_false: Any) -> Any:
    """Per-env choice between two batched trees; `mask` is [N] and broadcasts over trailing axes."""

    def pick(a: jax.Array, b: jax.Array) -> jax.Array:
        return jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b)

    return jax.tree.map(pick, on_true, on_false)
