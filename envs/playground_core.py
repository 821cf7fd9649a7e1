"""Adapts a MuJoCo Playground DM Control env (the `playground` extra) to the `Core` interface of
`envs.wrapper`: its reward and physics, under this suite's time limit and auto-resets.

Playground's env runs on MJX's JAX pipeline (`impl="jax"`, which runs on CPU and GPU alike; its
default, Warp, needs an NVIDIA GPU). The time limit is the run's `episode_length`, not
Playground's own config, and an action is repeated `action_repeat` control steps
(`names.ACTION_REPEAT`), its rewards summed.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from envs import names
from envs.wrapper import WrappedEnvSizes


@dataclasses.dataclass(frozen=True, eq=False)
class PlaygroundCore(WrappedEnvSizes):
    """One Playground env, stepped `action_repeat` control steps per action."""

    env: Any  # a mujoco_playground MjxEnv
    action_repeat: int = 1

    def reset(self, key: jax.Array) -> tuple[Any, jax.Array]:
        """Draws a random initial state; returns (Playground state, obs [O])."""
        state = self.env.reset(key)
        return state, state.obs

    def step(self, inner: Any, action: jax.Array) -> tuple[Any, ...]:
        """`action_repeat` control steps; returns (state, obs, summed reward, done)."""

        def one(carry, _):
            state, reward, done = carry
            state = self.env.step(state, action)
            return (state, reward + state.reward, jnp.maximum(done, state.done)), None

        zero = jnp.zeros((), jnp.float32)
        (state, reward, done), _ = jax.lax.scan(
            one, (inner, zero, zero), None, length=self.action_repeat
        )
        return state, state.obs, reward, done


def make_playground_core(name: str, **kwargs: Any) -> PlaygroundCore:
    """Builds `dmc/<task>` `name` on MJX's JAX pipeline; `kwargs` override Playground's config
    of the task (its `default_config()` keys, e.g. `ctrl_dt`)."""
    missing = names.playground_missing(name)
    if missing:
        raise ValueError(missing)
    from mujoco_playground import dm_control_suite

    from envs import mujoco_warnings

    mujoco_warnings.install()
    task = names.DMC_ENVS[name]
    env = dm_control_suite.load(task, config_overrides={"impl": "jax", **kwargs})
    return PlaygroundCore(env, names.ACTION_REPEAT.get(name, 1))
