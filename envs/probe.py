"""Tiny pure-JAX envs with closed-form optimal values, for testing learning code.

`bandit`: one-step episodes. obs = [1.0], one action a in [-1, 1], r(a) = 1 - (a - 0.5)^2, and every
step terminates. So Q(s, a) = r(a) exactly, with no bootstrap, for any gamma: a* = 0.5 and
Q*(s, a*) = V*(s) = 1.

`chain`: positions 0 .. L-1 (L = `length`, default 5), every episode starts at 0, obs = one-hot of
the position [L]. a > 0 moves right, a <= 0 moves left (floored at 0). Arriving at L-1 gives r = 1
and terminates; every other step gives r = 0. From position p the optimal policy (always right)
needs L-1-p steps and is paid on the last, so

    V*(p) = gamma^(L-2-p),  V*(s_0) = gamma^(L-2),
    Q*(p, right) = V*(p),   Q*(p, left) = gamma * V*(max(p-1, 0)),

and the optimal undiscounted return is 1. The end is reachable only if episode_length >= L-1; a
shorter time limit truncates every episode (the values above still hold for a learner that
bootstraps through truncations).

Both ignore the physics `backend`; the time limit and auto-resets come from `envs.wrapper.Env`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

CHAIN_LENGTH = 5
OPTIMAL_ACTION = {"bandit": 0.5, "chain": 1.0}  # a* in every state
PROBE_INFO = {
    "bandit": {"observation_size": 1, "action_size": 1, "terminates": True},
    "chain": {"observation_size": CHAIN_LENGTH, "action_size": 1, "terminates": True},
}


@dataclasses.dataclass(frozen=True)
class Bandit:
    """The one-step bandit; it has no state, so `inner` is a dummy int32 scalar."""

    observation_size: int = 1
    action_size: int = 1

    def reset(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        del key  # every episode is the same
        return jnp.zeros((), jnp.int32), jnp.ones(1, jnp.float32)

    def step(self, inner: jax.Array, action: jax.Array) -> tuple[jax.Array, ...]:
        reward = 1.0 - jnp.square(action[0] - OPTIMAL_ACTION["bandit"])
        return inner, jnp.ones(1, jnp.float32), reward, jnp.ones((), jnp.float32)


@dataclasses.dataclass(frozen=True)
class Chain:
    """The L-state chain; `inner` is the int32 position."""

    length: int = CHAIN_LENGTH

    def __post_init__(self) -> None:
        if not isinstance(self.length, int) or self.length < 2:
            raise ValueError(f"chain length must be an int >= 2, got {self.length!r}")

    @property
    def observation_size(self) -> int:
        return self.length

    @property
    def action_size(self) -> int:
        return 1

    def reset(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        del key  # every episode starts at position 0
        position = jnp.zeros((), jnp.int32)
        return position, self._obs(position)

    def step(self, position: jax.Array, action: jax.Array) -> tuple[jax.Array, ...]:
        position = jnp.clip(position + jnp.where(action[0] > 0, 1, -1), 0, self.length - 1)
        at_end = (position == self.length - 1).astype(jnp.float32)
        return position, self._obs(position), at_end, at_end

    def _obs(self, position: jax.Array) -> jax.Array:
        return jax.nn.one_hot(position, self.length, dtype=jnp.float32)


def make_probe_core(name: str, **kwargs: Any) -> Bandit | Chain:
    """Builds probe env `name` ("bandit" or "chain"); `kwargs` go to its constructor."""
    return {"bandit": Bandit, "chain": Chain}[name](**kwargs)


def optimal_value(name: str, gamma: float, length: int = CHAIN_LENGTH) -> float:
    """V*(s_0) of probe env `name` with discount `gamma` (see the module docstring).

    Args:
        name: "bandit" or "chain".
        gamma: the discount.
        length: the chain's L; ignored by the bandit.

    Returns:
        1 for the bandit; gamma^(L-2) for the chain.
    """
    if name == "bandit":
        return 1.0
    if name == "chain":
        return float(gamma ** (length - 2))
    raise ValueError(f"unknown probe env {name!r}; choose one of {tuple(PROBE_INFO)}")
