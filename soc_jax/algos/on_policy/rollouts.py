"""Option-critic and PPOC as `Algorithm`s: the parallel envs are the workers, and a chunk is a
scan of rollouts, each followed by one update, all inside one jitted, seed-vmapped program.

`rollout_algorithm` builds either on `common.assemble` from its nets, initial state, option
choice and update.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from soc_jax import normalization, step_sums
from soc_jax.algorithm import Acting, Algorithm, acting_from_trace, counter_metrics
from soc_jax.algos import common
from soc_jax.algos.on_policy import acting
from soc_jax.config import Config
from soc_jax.types import ActingParts, Counters, Metrics


def initial_fields(key: jax.Array, nets, env: Any) -> dict[str, Any]:
    """The fields of a fresh state that every option-critic on rollouts has."""
    k_params, k_env, k_state = jax.random.split(key, 3)
    params = nets.init(k_params)
    n = env.num_envs
    return dict(
        params=params,
        opt=nets.tx.init(params),
        stats=normalization.init_stats(nets.observation_size),
        env=env.reset(k_env),
        option=jnp.zeros(n, jnp.int32),
        episode_start=jnp.ones(n, bool),
        option_steps=jnp.zeros(n, jnp.int32),
        episode_return=jnp.zeros(n),
        key=k_state,
        counters=Counters.zeros(),
    )


# (state, rollout [T, N], nets, section, gamma, normalize) -> (state, per-update metrics)
Update = Callable[..., tuple[Any, Metrics]]


def rollout_and_update(state, nets, env: Any, cfg: Config, choose: acting.Choose, update: Update):
    """`rollout_length` steps of every worker, then one update. -> (state, metrics)."""
    section = cfg.algo_section

    def one_step(s, _):
        s, record, sums = acting.env_step(s, nets, env, choose, cfg.normalize_observations)
        return s, (record, sums)

    state, (steps, sums) = jax.lax.scan(one_step, state, None, section.rollout_length)
    state, losses = update(state, steps, nets, section, cfg.gamma, cfg.normalize_observations)
    return state, {**{k: jnp.sum(v) for k, v in sums.items()}, **losses}


def summarize_chunk(metrics: Metrics, num_options: int) -> Metrics:
    """Per-update metrics [U] -> chunk metrics: exact ratios of sums, mean losses."""
    total = {k: jnp.sum(v) for k, v in metrics.items() if k.startswith("sum/")}
    out = {
        **step_sums.training_figures(total, num_options),
        "options/beta_mean": step_sums.ratio(total["sum/beta"], total["sum/beta_steps"]),
    }
    out.update({k: jnp.mean(v) for k, v in metrics.items() if k.startswith("loss/")})
    out.update({k: jnp.sum(v) for k, v in metrics.items() if k.startswith("nonfinite/")})
    return out


def _chunk(state, nets, env: Any, cfg: Config, choose: acting.Choose, update: Update):
    updates = cfg.chunk_steps // cfg.algo_section.steps_per_update(cfg.num_envs)
    state, metrics = jax.lax.scan(
        lambda s, _: rollout_and_update(s, nets, env, cfg, choose, update), state, None, updates
    )
    return state, {
        **summarize_chunk(metrics, nets.num_options),
        **counter_metrics(state.counters),
        "count/updates": jnp.asarray(updates, jnp.float32),
    }


def _trace(
    state,
    key: jax.Array,
    forced: jax.Array,
    nets,
    eval_env: Any,
    cfg: Config,
    greedy: acting.Greedy,
):
    return acting.eval_trace(
        state.params,
        state.stats,
        key,
        nets,
        eval_env,
        cfg.normalize_observations,
        cfg.eval_termination,
        greedy,
        forced,
    )


def _acting(
    parts: ActingParts, deterministic: bool, nets, cfg: Config, greedy: acting.Greedy
) -> Acting | None:
    """`soc_jax.policy`'s acting: the evaluation's (deterministic only)."""
    if not deterministic:
        return None
    act, end = acting.evaluation_acting(
        parts.params, parts.stats, nets, cfg.normalize_observations, cfg.eval_termination, greedy
    )
    return acting_from_trace(act, end)


def rollout_algorithm(
    cfg: Config,
    env: Any,
    eval_env: Any,
    nets,
    init: Callable[[jax.Array], Any],
    choose: acting.Choose,
    greedy: acting.Greedy,
    update: Update,
) -> Algorithm:
    """The `Algorithm` of an option-critic on rollouts: `init(key)` one seed's state, `choose`
    its options in training and `greedy` at evaluation, `update` after every rollout."""

    def chunk(state, steps_done):
        del steps_done  # no schedule: every chunk does the same work
        return _chunk(state, nets, env, cfg, choose, update)

    return common.assemble(
        cfg,
        nets,
        init,
        chunk,
        functools.partial(_trace, nets=nets, eval_env=eval_env, cfg=cfg, greedy=greedy),
        env_axis_fields=("env", "option", "episode_start", "option_steps", "episode_return"),
        acting=functools.partial(_acting, nets=nets, cfg=cfg, greedy=greedy),
    )
