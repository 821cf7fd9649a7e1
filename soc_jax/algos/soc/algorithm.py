"""SOC as an `Algorithm`: init, one jitted seed-vmapped training chunk (act, store, update,
assigner), and evaluation with the assigner's silhouette."""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp

from soc_jax import buffer as buffer_lib
from soc_jax import evaluation_trace, normalization, step_sums, streams
from soc_jax.algorithm import (
    NONFINITE_STREAK,
    Algorithm,
    cond_with_zeros,
    counter_metrics,
    over_seeds,
)
from soc_jax.algos.soc import clustering, rollout
from soc_jax.algos.soc.acting import soc_acting
from soc_jax.algos.soc.networks import Agent, init_params, make_agent
from soc_jax.algos.soc.types import AssignerState, DeliberationState, SOCState
from soc_jax.algos.soc.update import assigner_init, assigner_step, update_step
from soc_jax.config import Config
from soc_jax.types import ActingParts, Counters, Metrics, Transition


def init_state(key: jax.Array, agent: Agent, env: Any, cfg: Config) -> SOCState:
    k_params, k_env, k_state = jax.random.split(key, 3)
    params, assigner_params = init_params(agent, k_params, cfg.algo_section.init_alpha)
    o, a, n = agent.observation_size, agent.action_size, env.num_envs
    example = Transition(
        obs=jnp.zeros(o),
        option=jnp.zeros((), jnp.int32),
        action=jnp.zeros(a),
        reward=jnp.zeros(()),
        terminal=jnp.zeros(()),
        truncated=jnp.zeros(()),
        next_obs=jnp.zeros(o),
    )
    zero = jnp.zeros((), jnp.int32)
    deliberation = None
    if cfg.algo_section.target_option_duration > 0 and agent.has_options:
        zero = jnp.zeros(())
        per_option = jnp.zeros(agent.num_options if agent.variants.per_option_duration else ())
        deliberation = DeliberationState(
            xi=per_option,
            adv_sq=zero,
            adv_weight=zero,
            acting_beta=per_option,
            acting_weight=per_option,
        )
    return SOCState(
        params=params,
        target_critic=jax.tree.map(jnp.copy, params.critic),  # no aliasing: safe to donate
        opt=agent.tx.init(params),
        assigner=AssignerState(
            params=assigner_params,
            opt=agent.assigner_tx.init(assigner_params),
            updates=zero,
            ready=jnp.zeros((), jnp.bool_),
            consecutive_skips=jnp.zeros((), jnp.int32),
        ),
        buffer=buffer_lib.init_buffer(example, cfg.algo_section.buffer_size),
        stats=normalization.init_stats(o + a),
        env=env.reset(k_env),
        option=jnp.zeros(n, jnp.int32),
        option_steps=jnp.zeros(n, jnp.int32),
        episode_return=jnp.zeros(n),
        key=k_state,
        counters=Counters.zeros(),
        deliberation=deliberation,
    )


def _gradient_updates(state: SOCState, key: jax.Array, agent: Agent, cfg: Config):
    def one(state, k_sample):
        batch = buffer_lib.sample(state.buffer, k_sample, cfg.algo_section.batch_size)
        return update_step(state, batch, agent, cfg)

    state, metrics = jax.lax.scan(
        one, state, jax.random.split(key, cfg.algo_section.updates_per_step)
    )
    return state, jax.tree.map(jnp.mean, metrics)


def assigner_start(cfg: Config) -> int:
    """Transitions after which the assigner is pre-trained: warm-up done and a window stored."""
    return max(cfg.algo_section.learning_starts, cfg.algo_section.assigner_window)


def train_iteration(
    state: SOCState, t: jax.Array, agent: Agent, env: Any, cfg: Config
) -> tuple[SOCState, Metrics]:
    """One env-batch step: act, store, `updates_per_step` updates, the assigner on schedule.

    `t` is the iteration index shared by all seeds, so every schedule is a real branch under vmap.
    """
    key, k_env, k_update, k_assign = jax.random.split(state.key, 4)
    done_before = t * cfg.num_envs
    done_after = done_before + cfg.num_envs
    state, transition, metrics = rollout.env_step(
        state.replace(key=key),
        k_env,
        done_before >= cfg.algo_section.learning_starts,
        agent,
        env,
        cfg,
    )
    state = state.replace(buffer=buffer_lib.add(state.buffer, transition))

    learn = done_after >= cfg.algo_section.learning_starts
    state, m_update = cond_with_zeros(
        learn, functools.partial(_gradient_updates, agent=agent, cfg=cfg), state, k_update
    )
    metrics.update({f"update/{k}": v for k, v in m_update.items()})
    metrics["count/update"] = learn.astype(jnp.float32)
    if state.params.option_bias is not None and agent.variants.recent_usage_states:
        bias = rollout.recent_usage_bias(
            state, streams.derive(k_update, "recent_usage"), agent, cfg
        )
        state = state.replace(params=state.params.replace(option_bias=bias))

    if agent.variants.trains_by_cluster:  # one cluster (K = 1): nothing to learn
        start, window = assigner_start(cfg), cfg.algo_section.assigner_window
        first = (done_before < start) & (done_after >= start)
        state, m_init = cond_with_zeros(
            first, functools.partial(assigner_init, agent=agent, cfg=cfg), state, k_assign
        )
        phase = done_after // window
        regular = (done_before >= start) & (phase > done_before // window)
        state, m_assign = cond_with_zeros(
            regular,
            functools.partial(assigner_step, agent=agent, cfg=cfg),
            state,
            streams.derive(k_assign, "assigner_steps"),
            phase,
        )
        metrics.update({f"update/{k}": v for k, v in {**m_init, **m_assign}.items()})
        metrics["count/assigner"] = regular.astype(jnp.float32)
    return state, metrics


def summarize_chunk(metrics: Metrics, num_options: int) -> Metrics:
    """Per-iteration metrics [I] -> chunk metrics: exact ratios of sums, means where work ran."""
    total = {k: jnp.sum(v) for k, v in metrics.items()}
    out = step_sums.training_figures(total, num_options)
    for name, values in metrics.items():
        if name.startswith("update/assigner/") and "pretrain" not in name:
            out[name[len("update/") :]] = step_sums.ratio(total[name], total["count/assigner"])
        elif name.startswith("update/"):
            weight = metrics["count/update"]
            out[name[len("update/") :]] = step_sums.ratio(
                jnp.sum(values * weight), total["count/update"]
            )
    if "update/assigner/pretrain_reconstruction" in metrics:
        out["assigner/pretrain_reconstruction"] = total["update/assigner/pretrain_reconstruction"]
    out["count/updates"] = total["count/update"]
    return out


def _chunk(state: SOCState, t0: jax.Array, agent: Agent, env: Any, cfg: Config):
    ts = t0 + jnp.arange(cfg.iterations_per_chunk, dtype=jnp.int32)
    state, metrics = jax.lax.scan(
        functools.partial(train_iteration, agent=agent, env=env, cfg=cfg), state, ts
    )
    return state, {
        **summarize_chunk(metrics, agent.num_options),
        **counter_metrics(state.counters),
        f"{NONFINITE_STREAK}_assigner": state.assigner.consecutive_skips,
    }


SILHOUETTE_POINTS = 512  # visited (s, a) pairs the silhouette is computed on: O(M^2) distances


def _evaluate(state: SOCState, key: jax.Array, agent: Agent, eval_env: Any, cfg: Config):
    k_trace, k_sample = jax.random.split(key)
    trace = _trace(state, k_trace, evaluation_trace.NOT_FORCED, agent, eval_env, cfg)
    return summarize_evaluation(trace, k_sample, agent.num_options)


def summarize_evaluation(trace: Metrics, key: jax.Array, num_options: int) -> Metrics:
    """Per-episode figures of one seed's trace, with the assigner's silhouette where it has one."""
    summary = evaluation_trace.summarize_trace(trace, num_options)
    if "latent" in trace:
        summary["silhouette"] = latent_silhouette(trace, key, num_options)
    return summary


def latent_silhouette(trace: Metrics, key: jax.Array, num_options: int) -> jax.Array:
    """Silhouette of the assigner's hard clusters in its latent space, on visited (s, a) pairs
    drawn without replacement from the alive steps of a trace. []"""
    alive = trace["alive"].reshape(-1)
    z = trace["latent"].reshape(alive.shape[0], -1)
    cluster = trace["cluster"].reshape(-1)
    m = min(SILHOUETTE_POINTS, alive.shape[0])
    # Gumbel top-m on log(alive): the dead steps come last, so they are picked only when fewer
    # than m steps are alive, and are then masked out.
    noise = jax.random.gumbel(key, alive.shape)
    idx = jax.lax.top_k(jnp.where(alive, noise, -jnp.inf), m)[1]
    valid = alive[idx] & (cluster[idx] >= 0)
    return clustering.silhouette(z[idx], jnp.maximum(cluster[idx], 0), valid, num_options)


def _trace(
    state: SOCState | ActingParts,
    key: jax.Array,
    forced: jax.Array,
    agent: Agent,
    eval_env: Any,
    cfg: Config,
):
    return rollout.eval_trace(
        state.params, state.stats, key, agent, eval_env, cfg, state.assigner, forced
    )


def make_soc(cfg: Config, env: Any, eval_env: Any) -> Algorithm:
    from soc_jax.option_quality import evaluation_metrics

    agent = make_agent(cfg, env.observation_size, env.action_size)
    s = cfg.num_seeds
    init = jax.jit(
        over_seeds(functools.partial(init_state, agent=agent, env=env, cfg=cfg), s, (0,))
    )

    def chunk_at(state: SOCState, steps_done: jax.Array):
        # Every schedule of an iteration reads its index, the env-batch steps done before it.
        return _chunk(state, steps_done // cfg.num_envs, agent, env, cfg)

    chunk = jax.jit(over_seeds(chunk_at, s, (0, None)), donate_argnums=0)
    evaluate = jax.jit(
        over_seeds(functools.partial(_evaluate, agent=agent, eval_env=eval_env, cfg=cfg), s, (0, 0))
    )
    trace = jax.jit(
        over_seeds(
            functools.partial(_trace, agent=agent, eval_env=eval_env, cfg=cfg), s, (0, 0, None)
        )
    )
    return Algorithm(
        agent=agent,
        init=init,
        train_chunk=chunk,
        chunk_steps=cfg.chunk_steps,
        evaluate=evaluate,
        trace=trace,
        summarize_trace=functools.partial(summarize_evaluation, num_options=agent.num_options),
        evaluation_metrics=evaluation_metrics,
        acting_parts=soc_acting_parts,
        env_axis_fields=("env", "option", "option_steps", "episode_return"),
        acting=functools.partial(soc_acting, agent=agent, cfg=cfg),
    )


def soc_acting_parts(state: SOCState, with_assigner: bool) -> ActingParts:
    """Parameters and statistics, and the assigner (without its optimiser) `with_assigner`."""
    assigner = state.assigner.replace(opt=None) if with_assigner else None
    return ActingParts(params=state.params, stats=state.stats, assigner=assigner)
