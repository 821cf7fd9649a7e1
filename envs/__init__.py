"""The env suite: Brax's envs (MJX by default) and pure-JAX probe envs, one interface.

Example:
    >>> env = envs.make_env("hopper", backend="mjx", episode_length=1000, num_envs=16)
    >>> state = env.reset(key)  # EnvState, leading axis [num_envs]
    >>> state = env.step(state, action, key)  # action [num_envs, A] in [-1, 1]; key: auto-resets

Importing `envs` (or `envs.names`) does not import Brax; the first use of `make_env` does.
"""

from __future__ import annotations

import importlib
from typing import Any

from envs.names import BRAX_ENVS, ENV_NAMES, PROBE_ENVS, TUNED_ENVS, canonical_name

_LAZY = {
    "ENV_INFO": "envs.registry",
    "make_env": "envs.registry",
    "EnvState": "envs.types",
    "Core": "envs.wrapper",
    "Env": "envs.wrapper",
    "probe": "envs.probe",
}

__all__ = [
    "BRAX_ENVS",
    "ENV_INFO",
    "ENV_NAMES",
    "PROBE_ENVS",
    "TUNED_ENVS",
    "Core",
    "Env",
    "EnvState",
    "canonical_name",
    "make_env",
    "probe",
]


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module 'envs' has no attribute {name!r}")
    module = importlib.import_module(_LAZY[name])
    return module if name == "probe" else getattr(module, name)
