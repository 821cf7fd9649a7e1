"""SOC's acting with options: one step of every env in a seed's batch, and its deterministic
evaluation trace."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from soc_jax import buffer as buffer_lib
from soc_jax import evaluation_trace, normalization, options, step_sums
from soc_jax.algos.soc import clustering, option_assignment, policy_over_options, targets
from soc_jax.algos.soc.networks import Agent, Assigner
from soc_jax.algos.soc.types import AssignerState, Params, SOCState
from soc_jax.algos.soc.update import observe_acting_beta
from soc_jax.config import Config
from soc_jax.types import Metrics, RunningStats, Transition


def _inputs(stats: RunningStats, obs: jax.Array, cfg: Config) -> jax.Array:
    return normalization.normalize(stats, obs) if cfg.normalize_observations else obs


def policy_act(
    params: Params,
    stats: RunningStats,
    obs: jax.Array,
    prev_option: jax.Array,
    need_option: jax.Array,
    key: jax.Array,
    agent: Agent,
    cfg: Config,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Steps 1-2 of acting: w ~ pi_Omega(. | s) where needed (online critics), a ~ pi(. | s, w).

    Returns (option [N] int32, action [N, A], logits [N, K]: Q_Omega / T without the usage
    bias, from which `option_usage_rule=sinkhorn` sets it).
    """
    k_values, k_option, k_action = jax.random.split(key, 3)
    x = _inputs(stats, obs, cfg)
    if not agent.has_options:  # nothing to choose: skip the K critic evaluations
        option = jnp.zeros_like(prev_option)
        logits = jnp.zeros(prev_option.shape + (agent.num_options,))
    else:
        q_omega = _online_option_values(agent, params, x, k_values, cfg)
        temperature = cfg.algo_section.option_temperature
        fresh = options.choose_options(
            k_option, q_omega, temperature, cfg.algo_section.option_epsilon, params.option_bias
        )
        option = jnp.where(need_option, fresh, prev_option)
        logits = q_omega / temperature
    mu, log_std = agent.policy.apply(params.policy, x)  # [N, K, A]
    mu_w = options.active_row(mu, option)
    log_std_w = options.active_row(log_std, option)
    action = jnp.tanh(mu_w + jnp.exp(log_std_w) * jax.random.normal(k_action, mu_w.shape))
    return option, action, logits


def greedy_act(
    params: Params,
    stats: RunningStats,
    obs: jax.Array,
    prev_option: jax.Array,
    need_option: jax.Array,
    agent: Agent,
    cfg: Config,
) -> tuple[jax.Array, jax.Array]:
    """Deterministic acting: w = argmax of a deterministic Q_Omega (`targets.mean_action_values`)
    where needed, a = tanh(mu_w(s)). Returns (option [N] int32, action [N, A])."""
    x = _inputs(stats, obs, cfg)
    mu, _ = agent.policy.apply(params.policy, x)
    temperature = cfg.algo_section.option_temperature
    q_omega = None
    if agent.has_options:
        q_omega = targets.mean_action_values(agent, params, x, mu)
    return greedy_choice(params, x, mu, prev_option, need_option, agent, q_omega, temperature)


def greedy_choice(
    params: Params,
    x: jax.Array,
    mu: jax.Array,
    prev_option: jax.Array,
    need_option: jax.Array,
    agent: Agent,
    q_omega: jax.Array | None,
    temperature: Any = 1.0,
) -> tuple[jax.Array, jax.Array]:
    """`greedy_act` on network inputs x [N, O] whose policy means mu [N, K, A] and deterministic
    Q_Omega [N, K] (None with one option) are computed."""
    option = prev_option
    if agent.has_options:
        greedy = options.greedy_options(q_omega, temperature, params.option_bias)
        option = jnp.where(need_option, greedy, prev_option)
    return option, jnp.tanh(options.active_row(mu, option))


def termination_probs(
    params: Params, stats: RunningStats, next_obs: jax.Array, agent: Agent, cfg: Config
) -> jax.Array:
    """beta(s') [N, K]. With one option the termination head has no effect on anything (the
    next option is that option again), so it is neither trained nor evaluated: beta = 0."""
    if not agent.has_options:
        return jnp.zeros(next_obs.shape[:-1] + (1,))
    return agent.termination.apply(params.termination, _inputs(stats, next_obs, cfg))


def random_act(
    prev_option: jax.Array, need_option: jax.Array, key: jax.Array, agent: Agent
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Warm-up: uniform options (re-drawn where needed) and uniform actions in [-1, 1]; the
    option logits are all 0 (a uniform choice)."""
    k_option, k_action = jax.random.split(key)
    n, k = prev_option.shape[0], agent.num_options
    fresh = jax.random.randint(k_option, (n,), 0, k, jnp.int32)
    action = jax.random.uniform(k_action, (n, agent.action_size), minval=-1.0, maxval=1.0)
    option = jnp.where(need_option, fresh, prev_option)
    return option, action, jnp.zeros((n, k))


def env_step(
    state: SOCState, key: jax.Array, learning: jax.Array, agent: Agent, env: Any, cfg: Config
) -> tuple[SOCState, Transition, Metrics]:
    """Act, step the envs, sample terminations (docs/decisions.md: acting).

    `learning` is shared by all seeds (a real branch under vmap): False during the warm-up, which
    acts uniformly at random unless `warmup_actions=policy`.
    """
    k_act, k_env, k_term = jax.random.split(key, 3)
    env_state = state.env
    need_option = state.option_steps == 0

    def act_with_policy():
        return policy_act(
            state.params, state.stats, env_state.obs, state.option, need_option, k_act, agent, cfg
        )

    if (
        cfg.algo_section.warmup_actions == "policy"
    ):  # Brax's prefill: the (untrained) policy acts throughout
        option, action, logits = act_with_policy()
    else:
        option, action, logits = jax.lax.cond(
            learning, act_with_policy, lambda: random_act(state.option, need_option, k_act, agent)
        )
    next_env = env.step(env_state, action, k_env)
    transition = Transition(
        obs=env_state.obs,
        option=option,
        action=action,
        reward=next_env.reward,
        terminal=next_env.terminated,
        truncated=next_env.truncated,
        next_obs=next_env.next_obs,
    )

    beta = termination_probs(state.params, state.stats, next_env.next_obs, agent, cfg)
    terminated_option = options.sample_termination(k_term, beta, option)
    episode_end = (next_env.terminated + next_env.truncated + next_env.nonfinite) > 0
    option_end = terminated_option | episode_end
    option_steps = jnp.where(option_end, 0, state.option_steps + 1)
    episode_return = state.episode_return + next_env.reward
    deliberation = state.deliberation
    if deliberation is not None:
        deliberation = observe_acting_beta(
            deliberation, options.active(beta, option), ~episode_end, option
        )

    ends = episode_end.astype(jnp.float32)
    # s' of an ended episode is never an s_t (the env resets), but the critic target reads it: its
    # rows join the statistics, paired with the action that led there, so that a terminal state
    # does not normalise to tens of stds.
    rows = jnp.concatenate([env_state.obs, next_env.next_obs], axis=0)
    stats = normalization.update_stats(
        state.stats,
        jnp.concatenate([rows, jnp.concatenate([action, action], axis=0)], axis=-1),
        jnp.concatenate([jnp.ones_like(ends), ends]),
    )
    counters = state.counters.replace(
        env_steps=state.counters.env_steps + env_state.obs.shape[0],
        nonfinite_env_resets=state.counters.nonfinite_env_resets
        + jnp.sum(next_env.nonfinite).astype(jnp.int32),
    )
    params = state.params
    if params.option_bias is not None:
        bias = agent.variants.acting_bias_step(
            params.option_bias, logits, option, cfg.algo_section.option_usage_balance
        )
        params = params.replace(option_bias=bias)
    new_state = state.replace(
        params=params,
        env=next_env,
        option=option,
        option_steps=option_steps,
        episode_return=jnp.where(episode_end, 0.0, episode_return),
        stats=stats,
        counters=counters,
        deliberation=deliberation,
    )
    metrics = step_sums.step_sums(
        option=option,
        num_options=agent.num_options,
        option_ends=option_end,
        option_end_steps=jnp.where(option_end, state.option_steps + 1, 0),
        episode_ends=ends,
        episode_return=episode_return,
        reward=next_env.reward,
    )
    return new_state, transition, metrics


def recent_usage_bias(state: SOCState, key: jax.Array, agent: Agent, cfg: Config) -> jax.Array:
    """`option_usage_states=recent`: b <- (1 - rate) b + rate g, g the `balancing_potentials` of
    acting's logits Q_Omega / T at `option_usage_sample` states drawn uniformly from the newest
    `option_usage_window` transitions of the buffer, on the current networks. [K]

    At the envs' current states b averages potentials of the networks as they were over the
    last 1 / rate steps. The per-option offsets of Q_Omega move faster than that: on halfcheetah
    (200k steps) the stored b was up to 2.7 logits from the potentials of the same states on the
    current networks, which gave one option 0.80-0.90 of the greedy choices."""
    buffer = state.buffer
    window = jnp.clip(buffer.size, 1, cfg.algo_section.option_usage_window)
    k_age, k_values = jax.random.split(key)
    age = jax.random.randint(k_age, (cfg.algo_section.option_usage_sample,), 0, window)
    idx = (buffer.position - 1 - age) % buffer_lib.capacity_of(buffer)
    params = state.params
    x = _inputs(state.stats, buffer.data.obs[idx], cfg)
    temperature = cfg.algo_section.option_temperature
    logits = _online_option_values(agent, params, x, k_values, cfg) / temperature
    return policy_over_options.sinkhorn_step(
        params.option_bias, logits, cfg.algo_section.option_usage_balance
    )


def eval_trace(
    params: Params,
    stats: RunningStats,
    key: jax.Array,
    agent: Agent,
    env: Any,
    cfg: Config,
    assigner: AssignerState | None = None,
    forced: jax.Array | int = evaluation_trace.NOT_FORCED,
) -> Metrics:
    """`env.num_envs` evaluation episodes in parallel: mean actions, greedy option choice on a
    deterministic Q_Omega (`targets.mean_action_values`), and options that end by
    `cfg.eval_termination` (sampled from beta by default: the trace is then a function of `key`).
    Each env runs its first episode only; `alive` marks the steps that belong to it. `forced` = w
    runs option w alone (`evaluation_trace.run_trace`).

    Returns:
        The per-step [T, N] arrays of `evaluation_trace.run_trace`, beta being the termination
        head's, with option_entropy (of pi_Omega(. | s) on the deterministic Q_Omega, at the
        agent's temperature); with an `assigner`, also cluster (the DEC cluster of (s, a), -1
        before the assigner is ready) and latent [T, N, d].
    """
    n = env.num_envs
    use_dec = assigner is not None and agent.variants.trains_by_cluster

    def act(obs, option, need_option):
        x = _inputs(stats, obs, cfg)
        mu, log_std = agent.policy.apply(params.policy, x)  # all K: distinctness reads them
        if agent.has_options:
            q_omega = targets.mean_action_values(agent, params, x, mu)
            temperature = cfg.algo_section.option_temperature
            logits = options.option_logits(q_omega, temperature, params.option_bias)
            option_entropy = options.entropy(jax.nn.softmax(logits))
        else:
            q_omega, option_entropy, temperature = None, jnp.zeros(n), 1.0
        option, action = greedy_choice(
            params, x, mu, option, need_option, agent, q_omega, temperature
        )
        extras = {"option_entropy": option_entropy}
        if use_dec:
            x_dec = option_assignment.assigner_features(
                stats, obs, action, cfg.algo_section.assigner_input
            )
            z, centres = agent.assigner.apply(assigner.params, x_dec, method=Assigner.encode)
            cluster = jnp.argmax(
                clustering.soft_assignment(z, centres, cfg.algo_section.dec_nu), axis=-1
            )
            extras["cluster"] = jnp.where(assigner.ready, cluster, -1).astype(jnp.int32)
            extras["latent"] = z
        return evaluation_trace.Acted(option, action, mu, log_std, extras)

    end = evaluation_trace.end_by_beta(
        lambda next_obs: termination_probs(params, stats, next_obs, agent, cfg),
        cfg.eval_termination,
    )
    return evaluation_trace.run_trace(key, env, act, end, forced=forced)


def _online_option_values(
    agent: Agent, params: Params, x: jax.Array, key: jax.Array, cfg: Config
) -> jax.Array:
    """Q_Omega(s, .) [N, K] from the online networks: what the agent acts on."""
    return targets.agent_option_values(
        agent, params, params.critic, x, key, cfg.algo_section.option_temperature
    )[0]
