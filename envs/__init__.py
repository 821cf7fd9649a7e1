"""The env suite: Brax locomotion envs (MJX by default) and pure-JAX probe envs, one interface.

Example:
    >>> env = envs.make_env("hopper", backend="mjx", episode_length=1000, num_envs=16)
    >>> state = env.reset(key)  # EnvState, leading axis [num_envs]
    >>> state = env.step(state, action, key)  # action [num_envs, A] in [-1, 1]; key: auto-resets
"""

from envs import probe
from envs.registry import ENV_INFO, ENV_NAMES, make_env
from envs.types import EnvState
from envs.wrapper import Core, Env

__all__ = ["ENV_INFO", "ENV_NAMES", "Core", "Env", "EnvState", "make_env", "probe"]
