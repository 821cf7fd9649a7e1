"""What the baselines of `soc_jax/algos/` share: the jitted, seed-vmapped `Algorithm` around
their unbatched functions, the observation statistics and counters of an env step, and the
training figures of a chunk's sums (`soc_jax/step_sums.py`)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from soc_jax import evaluation_trace, normalization
from soc_jax.algorithm import Algorithm, over_seeds
from soc_jax.config import Config
from soc_jax.option_quality import evaluation_metrics
from soc_jax.types import ActingParts, Counters, Metrics, RunningStats


def summarize_trace(trace: Metrics, key: jax.Array, num_options: int) -> Metrics:
    del key  # nothing of these algorithms' figures is sampled
    return evaluation_trace.summarize_trace(trace, num_options)


def assemble(
    cfg: Config,
    nets: Any,
    init: Callable[[jax.Array], Any],
    chunk: Callable[[Any, jax.Array], tuple[Any, Metrics]],
    trace: Callable[[Any, jax.Array, jax.Array], Metrics],
    env_axis_fields: tuple[str, ...],
    acting: Callable | None = None,
) -> Algorithm:
    """The `Algorithm` of one seed's init(key), chunk(state, env steps done) and
    trace(state or ActingParts, key, forced option): jitted over `cfg.num_seeds` seeds, evaluated
    by `evaluation_trace.summarize_trace` of the trace. `nets` needs `num_options`."""
    s, k = cfg.num_seeds, nets.num_options

    def evaluate(state, key):
        return summarize_trace(trace(state, key, evaluation_trace.NOT_FORCED), key, k)

    return Algorithm(
        agent=nets,
        init=jax.jit(over_seeds(init, s, (0,))),
        train_chunk=jax.jit(over_seeds(chunk, s, (0, None)), donate_argnums=0),
        chunk_steps=cfg.chunk_steps,
        evaluate=jax.jit(over_seeds(evaluate, s, (0, 0))),
        trace=jax.jit(over_seeds(trace, s, (0, 0, None))),
        summarize_trace=lambda trace, key: summarize_trace(trace, key, k),
        evaluation_metrics=evaluation_metrics,
        acting_parts=lambda state, _with_assigner: ActingParts(state.params, state.stats),
        env_axis_fields=env_axis_fields,
        acting=acting,
    )


def observe(
    stats: RunningStats, counters: Counters, obs: jax.Array, next_env: Any
) -> tuple[RunningStats, Counters]:
    """The observation statistics and counters after a step from obs [N, S] to `next_env`.

    A terminal s' is never an s_t, but a bootstrap reads it: where the episode ended, it joins
    the statistics."""
    ends = ((next_env.terminated + next_env.truncated + next_env.nonfinite) > 0).astype(jnp.float32)
    stats = normalization.update_stats(
        stats,
        jnp.concatenate([obs, next_env.next_obs], axis=0),
        jnp.concatenate([jnp.ones_like(ends), ends]),
    )
    counters = counters.replace(
        env_steps=counters.env_steps + obs.shape[0],
        nonfinite_env_resets=counters.nonfinite_env_resets
        + jnp.sum(next_env.nonfinite).astype(jnp.int32),
    )
    return stats, counters
