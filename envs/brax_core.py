"""Adapts a raw (unwrapped) Brax env to the `Core` interface of `envs.wrapper`."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import warnings
from typing import Any

import jax

# Noise on every start, about things this project does not use: MuJoCo's optional Warp backend
# prints that it is not installed (twice, on stdout), and Brax warns at every model load that its
# own pipelines are unmaintained (the MJX pipeline that the suite uses by default is MuJoCo's).
warnings.filterwarnings("ignore", message="Brax System, piplines and environments are not actively")
with contextlib.redirect_stdout(io.StringIO()):
    from brax import envs as brax_envs

from envs import mujoco_warnings  # noqa: E402
from envs.wrapper import WrappedEnvSizes  # noqa: E402

mujoco_warnings.install()


@dataclasses.dataclass(frozen=True, eq=False)
class BraxCore(WrappedEnvSizes):
    """One Brax env with its reward and termination, and none of Brax's training wrappers."""

    env: brax_envs.Env

    def reset(self, key: jax.Array) -> tuple[brax_envs.State, jax.Array]:
        """Draws a random initial state; returns (Brax state, obs [O])."""
        state = self.env.reset(key)
        return state, state.obs

    def step(self, inner: brax_envs.State, action: jax.Array) -> tuple[Any, ...]:
        """One control step (`n_frames` physics steps); returns (state, obs, reward, done)."""
        state = self.env.step(inner, action)
        return state, state.obs, state.reward, state.done


def make_brax_core(name: str, backend: str, **kwargs: Any) -> BraxCore:
    """Builds Brax env `name` on physics `backend`; `kwargs` go to its constructor."""
    return BraxCore(brax_envs.get_environment(name, backend=backend, **kwargs))
