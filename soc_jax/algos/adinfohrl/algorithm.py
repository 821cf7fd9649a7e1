"""AdInfoHRL as an `Algorithm`: a chunk is a scan of env-batch steps, each followed by its TD3
updates and, once per on-policy window, the option network's updates, all inside one jitted,
seed-vmapped program."""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp

from soc_jax import buffer as buffer_lib
from soc_jax import normalization, step_sums
from soc_jax.algorithm import Acting, Algorithm, acting_from_trace, cond_with_zeros, counter_metrics
from soc_jax.algos import common
from soc_jax.algos.adinfohrl import acting, update
from soc_jax.algos.adinfohrl.networks import AdInfoHRLNets, make_nets
from soc_jax.algos.adinfohrl.types import AdInfoHRLState, Step
from soc_jax.config import Config
from soc_jax.types import ActingParts, Counters, Metrics


def nets_from_config(cfg: Config, observation_size: int, action_size: int) -> AdInfoHRLNets:
    section = cfg.algo_section
    return make_nets(
        cfg.num_options,
        observation_size,
        action_size,
        (section.hidden_size, section.hidden_size_2),
        section.actor_lr,
        section.critic_lr,
        section.option_lr,
        section.output_init_scale,
    )


def init_state(key: jax.Array, nets: AdInfoHRLNets, env: Any, cfg: Config) -> AdInfoHRLState:
    k_params, k_env, k_state = jax.random.split(key, 3)
    params = nets.init(k_params)
    s, a, n = nets.observation_size, nets.action_size, env.num_envs
    example = Step(
        obs=jnp.zeros(s),
        action=jnp.zeros(a),
        reward=jnp.zeros(()),
        terminal=jnp.zeros(()),
        next_obs=jnp.zeros(s),
        log_behaviour=jnp.zeros(()),
    )
    return AdInfoHRLState(
        params=params,
        target=jax.tree.map(jnp.copy, params),  # no aliasing: safe to donate
        actor_opt=nets.actor_tx.init(params.actor),
        critic_opt=nets.critic_tx.init(params.critic),
        option_opt=nets.option_tx.init(params.option),
        buffer=buffer_lib.init_buffer(example, cfg.algo_section.buffer_size),
        stats=normalization.init_stats(s),
        env=env.reset(k_env),
        option=jnp.zeros(n, jnp.int32),
        option_log_prob=jnp.zeros(n),
        option_age=jnp.zeros(n, jnp.int32),
        episode_return=jnp.zeros(n),
        key=k_state,
        counters=Counters.zeros(),
    )


GROUPS = ("critic", "actor", "option")  # metrics "<group>/x" are sums over "count/<group>" steps


def td3_updates(state: AdInfoHRLState, t: jax.Array, key: jax.Array, nets, cfg: Config):
    """`updates_per_step` critic steps; an actor step (and the targets) after every
    `policy_delay`-th. The update index derives from t, shared by all seeds, so the delay is a
    real branch under vmap. -> (state, metrics summed over the steps)."""
    section = cfg.algo_section
    u = section.updates_per_step

    def one(state, inputs):
        j, k = inputs
        k_critic, k_sample, k_actor = jax.random.split(k, 3)
        batch = buffer_lib.sample(state.buffer, k_sample, section.batch_size)
        state, m_critic = update.critic_step(
            state, batch, k_critic, nets, section, cfg.gamma, cfg.normalize_observations
        )

        def actor(state):
            actor_batch = buffer_lib.sample(state.buffer, k_actor, section.actor_batch_size)
            return update.actor_step(state, actor_batch, nets, section, cfg.normalize_observations)

        due = (t * u + j) % section.policy_delay == 0
        state, m_actor = cond_with_zeros(due, actor, state)
        counts = {"count/critic": jnp.ones(()), "count/actor": due.astype(jnp.float32)}
        return state, {**m_critic, **m_actor, **counts}

    state, metrics = jax.lax.scan(one, state, (jnp.arange(u), jax.random.split(key, u)))
    return state, jax.tree.map(jnp.sum, metrics)


def option_updates(state: AdInfoHRLState, key: jax.Array, nets, cfg: Config):
    """`option_updates` minibatch steps of the option network on the newest `option_window`
    transitions, the on-policy window: a later window holds none of them. The window's target
    values are computed once before the steps (`update.window_targets`). -> (state, sums)."""
    section = cfg.algo_section
    window = buffer_lib.newest(state.buffer, section.option_window)
    targets = update.window_targets(
        state.target, state.stats, window, nets, cfg.normalize_observations
    )

    def one(state, k):
        k_sample, k_step = jax.random.split(k)
        idx = jax.random.randint(k_sample, (section.option_batch_size,), 0, section.option_window)
        rows = lambda tree: jax.tree.map(lambda x: x[idx], tree)  # noqa: E731
        return update.option_step(
            state,
            rows(window),
            rows(targets),
            k_step,
            nets,
            section,
            cfg.gamma,
            cfg.normalize_observations,
        )

    keys = jax.random.split(key, section.option_updates)
    state, metrics = jax.lax.scan(one, state, keys)
    metrics = jax.tree.map(jnp.sum, metrics)
    return state, {**metrics, "count/option": jnp.asarray(section.option_updates, jnp.float32)}


def train_iteration(state: AdInfoHRLState, t: jax.Array, nets, env: Any, cfg: Config):
    """One env-batch step: act, store, the TD3 updates, the option network on schedule. `t` is
    the iteration index shared by all seeds, so every schedule is a real branch under vmap."""
    section = cfg.algo_section
    key, k_update, k_option = jax.random.split(state.key, 3)
    done_before = t * cfg.num_envs
    done_after = done_before + cfg.num_envs
    state, step, metrics = acting.env_step(
        state.replace(key=key),
        done_before < section.random_steps,
        nets,
        env,
        section,
        cfg.normalize_observations,
    )
    state = state.replace(buffer=buffer_lib.add(state.buffer, step))
    learn = done_after >= section.learning_starts
    state, m_td3 = cond_with_zeros(
        learn, functools.partial(td3_updates, nets=nets, cfg=cfg), state, t, k_update
    )
    window = section.option_window
    new_window = (done_after // window > done_before // window) & learn
    state, m_option = cond_with_zeros(
        new_window & (section.option_updates > 0),
        functools.partial(option_updates, nets=nets, cfg=cfg),
        state,
        k_option,
    )
    return state, {**metrics, **m_td3, **m_option}


def summarize_chunk(metrics: Metrics, num_options: int) -> Metrics:
    """Per-iteration metrics [I] -> chunk metrics: exact ratios of sums, and each update
    metric's mean over the steps of its group that ran."""
    total = {k: jnp.sum(v) for k, v in metrics.items()}
    out = step_sums.training_figures(total, num_options)
    for name, value in total.items():
        group = name.partition("/")[0]
        if group in GROUPS:
            out[name] = step_sums.ratio(value, total[f"count/{group}"])
        elif group == "nonfinite":
            out[name] = value
    out["count/updates"] = total["count/critic"]
    out["count/option_updates"] = total["count/option"]
    return out


def _chunk(state: AdInfoHRLState, t0: jax.Array, nets, env: Any, cfg: Config):
    ts = t0 + jnp.arange(cfg.iterations_per_chunk, dtype=jnp.int32)
    state, metrics = jax.lax.scan(
        functools.partial(train_iteration, nets=nets, env=env, cfg=cfg), state, ts
    )
    return state, {**summarize_chunk(metrics, nets.num_options), **counter_metrics(state.counters)}


def _trace(
    state, key: jax.Array, forced: jax.Array, nets: AdInfoHRLNets, eval_env: Any, cfg: Config
):
    section = cfg.algo_section
    return acting.eval_trace(
        state.params,
        state.stats,
        key,
        nets,
        eval_env,
        cfg.normalize_observations,
        section.option_period,
        section.exploration_noise,
        forced,
    )


def _acting(
    parts: ActingParts, deterministic: bool, nets: AdInfoHRLNets, cfg: Config
) -> Acting | None:
    """`soc_jax.policy`'s acting: the evaluation's (deterministic only)."""
    if not deterministic:
        return None
    section = cfg.algo_section
    return acting_from_trace(
        *acting.evaluation_acting(
            parts.params,
            parts.stats,
            nets,
            cfg.normalize_observations,
            section.option_period,
            section.exploration_noise,
        )
    )


def make_adinfohrl(cfg: Config, env: Any, eval_env: Any) -> Algorithm:
    nets = nets_from_config(cfg, env.observation_size, env.action_size)

    def chunk(state, steps_done):
        # Every schedule of an iteration reads its index, the env-batch steps done before it.
        return _chunk(state, steps_done // cfg.num_envs, nets, env, cfg)

    return common.assemble(
        cfg,
        nets,
        functools.partial(init_state, nets=nets, env=env, cfg=cfg),
        chunk,
        functools.partial(_trace, nets=nets, eval_env=eval_env, cfg=cfg),
        env_axis_fields=("env", "option", "option_log_prob", "option_age", "episode_return"),
        acting=functools.partial(_acting, nets=nets, cfg=cfg),
    )
