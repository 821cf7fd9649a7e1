"""`make_env`: maps a name to a batched env with a time limit, and documents each env's sizes."""

from __future__ import annotations

import numbers
from typing import Any

from envs import names, probe
from envs.wrapper import Env

# Defaults of the Brax env constructors (brax 0.14.2), the same on every backend. `dt` is seconds
# per control step (timestep x n_frames); `terminates` says whether the env has a true termination.
_BRAX_INFO = {
    "ant": {"observation_size": 27, "action_size": 8, "dt": 0.05, "terminates": True},
    "hopper": {"observation_size": 11, "action_size": 3, "dt": 0.008, "terminates": True},
    "walker2d": {"observation_size": 17, "action_size": 6, "dt": 0.008, "terminates": True},
    "halfcheetah": {"observation_size": 17, "action_size": 6, "dt": 0.05, "terminates": False},
    "reacher": {"observation_size": 11, "action_size": 2, "dt": 0.02, "terminates": False},
}
_BULLET = {
    "ant": "AntBulletEnv-v0",
    "hopper": "HopperBulletEnv-v0",
    "walker2d": "Walker2DBulletEnv-v0",
    "halfcheetah": "HalfCheetahBulletEnv-v0",
    "reacher": "ReacherBulletEnv-v0",
}

# name -> the supported backends (() = pure JAX, `backend` is ignored) and, for the tuned and
# probe envs, the sizes with the default kwargs and the PyBullet env each Brax env stands in for
# (tests/test_envs.py checks built envs against them). Other Brax envs take their sizes from the
# built env.
ENV_INFO: dict[str, dict[str, Any]] = {
    **{
        name: {"backends": names.ENV_BACKENDS[name], "bullet": None}
        for name in names.ENV_NAMES
        if name in names.BRAX_ENVS
    },
    **{
        name: {**info, "backends": names.ENV_BACKENDS[name], "bullet": _BULLET[name]}
        for name, info in _BRAX_INFO.items()
    },
    **{name: {**info, "backends": (), "bullet": None} for name, info in probe.PROBE_INFO.items()},
    **{name: {"backends": names.ENV_BACKENDS[name], "bullet": None} for name in names.DMC_ENVS},
}
ENV_NAMES = names.ENV_NAMES


def make_env(
    name: str,
    backend: str = "mjx",
    episode_length: int = 1000,
    num_envs: int = 16,
    **kwargs: Any,
) -> Env:
    """Builds `num_envs` parallel copies of env `name` with episodes of at most `episode_length`.

    Args:
        name: one of `ENV_NAMES`, in any case (`Hopper` is `hopper`), or Playground's name of a
            DM Control task (`CheetahRun` is `dmc/cheetah_run`).
        backend: physics pipeline, one of `ENV_INFO[name]["backends"]`; probe envs ignore it.
        episode_length: the time limit in steps; reaching it truncates (never terminates).
        num_envs: batch size, static.
        **kwargs: passed to the env's constructor (e.g. `terminate_when_unhealthy` for Brax
            envs, `length` for the chain, Playground config keys for `dmc/` tasks).

    Returns:
        An `Env`; its `reset(key)` and `step(state, action, key)` return `EnvState`s.

    Raises:
        ValueError: for an unknown name, an unsupported backend, or a size below 1.
    """
    name = names.canonical_name(name)  # UnknownEnvError is a ValueError
    backends = ENV_INFO[name]["backends"]
    if backends and backend not in backends:
        raise ValueError(
            f"env {name!r} does not support backend {backend!r}; choose one of {backends}"
        )
    _check_count("episode_length", episode_length)
    _check_count("num_envs", num_envs)
    if name in names.DMC_ENVS:
        from envs import playground_core

        core = playground_core.make_playground_core(name, **kwargs)
    elif backends:
        from envs import brax_core

        core = brax_core.make_brax_core(name, backend, **kwargs)
    else:
        core, backend = probe.make_probe_core(name, **kwargs), "jax"
    return Env(
        name=name,
        backend=backend,
        observation_size=core.observation_size,
        action_size=core.action_size,
        episode_length=int(episode_length),
        num_envs=int(num_envs),
        core=core,
    )


def _check_count(what: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"{what} must be an int >= 1, got {value!r}")
