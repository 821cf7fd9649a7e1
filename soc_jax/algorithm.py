"""The `Algorithm` interface the host loop drives, and what every algorithm builds one with:
seed keys, the seed-vmapped (or solo) jit, skippable work under `lax.cond`, the chunk's counters.

The host loop in `train.py` only sees this interface, so every algorithm (`soc_jax/algos/`)
runs on one loop, logger and checkpointer.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from soc_jax.config import Config
from soc_jax.types import ActingParts, Counters, Metrics


def _no_memory(num_envs: int) -> None:
    del num_envs


class Acting(NamedTuple):
    """One seed's acting with an option that persists between steps, as `soc_jax.policy` runs it.

    A step at observation s first asks `end` whether the option that acted before s ends at s (an
    `evaluation_trace.End`, called with s as its s' and "an episode starts at s" as its done),
    then `act` picks the option where one is needed and that option's action. Both are the
    functions of the algorithm's own evaluation trace (or of its training, deterministic=False),
    so that a loaded policy acts as the evaluation does.
    """

    # (memory, obs s [N, O], the option before s [N] int32, episode start at s [N] bool, key)
    # -> (beta of that option at s [N], whether it ends at s [N] bool, the next memory)
    end: Callable[[Any, jax.Array, jax.Array, jax.Array, jax.Array], tuple[Any, Any, Any]]
    # (obs s [N, O], the option before s [N], a new option needed [N] bool, key)
    # -> (the option active at s [N] int32, its action [N, A] in [-1, 1])
    act: Callable[[jax.Array, jax.Array, jax.Array, jax.Array], tuple[jax.Array, jax.Array]]
    # num_envs -> what `end` carries between steps at the start (None: nothing)
    initial_memory: Callable[[int], Any] = _no_memory


def acting_from_trace(act: Callable, end: Callable, initial_memory=_no_memory) -> Acting:
    """The `Acting` of an evaluation trace's `act` and `end` (`evaluation_trace.run_trace`):
    deterministic actions, so `act` draws nothing from its key."""

    def step(obs, option, need_option, key):
        del key
        acted = act(obs, option, need_option)
        return acted.option, acted.action

    return Acting(end=end, act=step, initial_memory=initial_memory)


class Algorithm(NamedTuple):
    """What the host loop needs. Every function but `evaluation_metrics` is jitted; leading axis
    of states = seeds."""

    agent: Any
    init: Callable[[jax.Array], Any]  # seed keys [S] -> state
    # (state, env steps per seed done before the chunk [] int32) -> (state, chunk metrics)
    train_chunk: Callable[[Any, jax.Array], tuple[Any, Metrics]]
    chunk_steps: int  # env steps per seed one `train_chunk` advances
    evaluate: Callable[[Any, jax.Array], Metrics]  # (state, keys [S]) -> per-seed episode sums
    # (state or ActingParts, keys [S], forced option []) -> per-step [S, T, N] traces: the
    # policy over options choosing at evaluation_trace.NOT_FORCED, else option w alone
    trace: Callable[[Any, jax.Array, jax.Array], Metrics]
    # (one seed's trace, key) -> its per-episode sums, as `evaluate` returns them
    summarize_trace: Callable[[Metrics, jax.Array], Metrics]
    # host side: `evaluate`'s per-seed episode sums -> the logged eval/* figures
    evaluation_metrics: Callable[[Metrics], dict[str, Any]]
    # (state, with_assigner) -> what `trace` reads of a state, so a checkpoint restores only it
    acting_parts: Callable[[Any, bool], ActingParts]
    # The state's top-level fields whose every leaf is [seeds, num_envs, ...]: what
    # `shard=env` splits across devices (soc_jax/sharding.py); every other leaf is replicated.
    env_axis_fields: tuple[str, ...]
    # (one seed's ActingParts, deterministic) -> how that seed acts step by step, for
    # `soc_jax.policy`; None where the algorithm has no such acting (deterministic=False of an
    # algorithm that acts only as its evaluation does). Called inside jit: parts may be traced.
    acting: Callable[[ActingParts, bool], Acting | None] | None = None


def seed_keys(cfg: Config) -> jax.Array:
    """Seed i of a sweep is the solo run with seed = cfg.seed + i."""
    return jnp.stack([jax.random.key(cfg.seed + i) for i in range(cfg.num_seeds)])


def cond_with_zeros(pred: jax.Array, fn: Callable, state: Any, *args):
    """lax.cond(pred, fn, skip): the skipped branch returns the state and zero metrics."""
    _, shapes = jax.eval_shape(fn, state, *args)
    zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
    return jax.lax.cond(pred, fn, lambda s, *_: (s, zeros), state, *args)


# A chunk metric whose name starts so is a run of consecutive non-finite steps of one part (this
# name alone: the updates'; `_<part>` after it: another optimiser's, e.g. SOC's assigner). The
# host loop stops when one of them reaches max_nonfinite.
NONFINITE_STREAK = "counters/consecutive_nonfinite"


def counter_metrics(c: Counters) -> Metrics:
    """The counters a chunk reports; the host loop stops on the NONFINITE_STREAK ones."""
    return {
        "counters/nonfinite_updates": c.nonfinite_updates,
        NONFINITE_STREAK: c.consecutive_nonfinite,
        "counters/nonfinite_env_resets": c.nonfinite_env_resets,
        "counters/env_steps": c.env_steps,
    }


def over_seeds(fn: Callable, num_seeds: int, in_axes: tuple[int | None, ...]) -> Callable:
    """`jax.vmap(fn, in_axes)` over the leading seed axis, except that one seed runs unbatched.

    Same interface either way (a leading axis of size 1). Unbatched, XLA sees plain matmuls and
    gathers instead of batch-1 dot_generals and batched gathers, which its CPU code ran 9-23 %
    slower (experiments/PERF.md).
    """
    if num_seeds > 1:
        return jax.vmap(fn, in_axes=in_axes)

    def solo(*args):
        squeezed = [
            jax.tree.map(lambda x: x[0], a) if axis == 0 else a
            for a, axis in zip(args, in_axes, strict=True)
        ]
        return jax.tree.map(lambda x: x[None], fn(*squeezed))

    return solo


def make_from_config(cfg: Config, eval_episodes: int | None = None) -> Algorithm:
    """The training env, the eval env (`eval_episodes` parallel episodes) and `cfg.algo`'s
    algorithm on them."""
    import envs  # the env suite imports Brax; keep `soc_jax.config` users free of it
    from soc_jax import algos

    def build(num_envs: int):
        return envs.make_env(
            cfg.env, backend=cfg.backend, episode_length=cfg.episode_length, num_envs=num_envs
        )

    make = algos.builder(cfg.algo)
    return make(cfg, build(cfg.num_envs), build(eval_episodes or cfg.eval_episodes))
