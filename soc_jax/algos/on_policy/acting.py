"""How option-critic and PPOC act: terminations sampled at s_t, a step of every env of a seed's
batch, and the deterministic evaluation trace.

How a new option is chosen is an argument (`Choose`, `Greedy`): option-critic's is epsilon-greedy
on Q_Omega, PPOC's a learned softmax policy over options.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from soc_jax import evaluation_trace, normalization, options, step_sums
from soc_jax.algos import common
from soc_jax.algos.on_policy.networks import OptionCriticNets, OptionCriticParams
from soc_jax.algos.on_policy.types import OptionCriticState, RolloutStep
from soc_jax.types import Metrics, RunningStats

# (key, params, inputs x [N, O], Q_Omega(x) [N, K]) -> the options to start [N] int32
Choose = Callable[[jax.Array, Any, jax.Array, jax.Array], jax.Array]
# (params, x, Q_Omega(x)) -> the evaluation-time option [N] int32
Greedy = Callable[[Any, jax.Array, jax.Array], jax.Array]


def network_inputs(stats: RunningStats, obs: jax.Array, normalize: bool) -> jax.Array:
    return normalization.normalize(stats, obs) if normalize else obs


def env_step(
    state: OptionCriticState, nets: OptionCriticNets, env: Any, choose: Choose, normalize: bool
) -> tuple[OptionCriticState, RolloutStep, Metrics]:
    """The active option may end at s_t (beta sampled there); where it did, or an episode starts,
    `choose` picks an option; its policy acts; the envs step."""
    key, k_term, k_choose, k_action, k_env = jax.random.split(state.key, 5)
    env_state = state.env
    x = network_inputs(state.stats, env_state.obs, normalize)
    q, beta, mu, log_std = nets.apply(state.params, x)
    start = state.episode_start
    terminated = options.sample_termination(k_term, beta, state.option) & ~start
    need_option = start | terminated
    option = jnp.where(need_option, choose(k_choose, state.params, x, q), state.option)
    mu_w = options.active_row(mu, option)
    log_std_w = options.active_row(log_std, option)
    pre_tanh = mu_w + jnp.exp(log_std_w) * jax.random.normal(k_action, mu_w.shape)
    next_env = env.step(env_state, jnp.tanh(pre_tanh), k_env)

    episode_end = (next_env.terminated + next_env.truncated + next_env.nonfinite) > 0
    step = RolloutStep(
        obs=env_state.obs,
        option=option,
        prev_option=state.option,
        episode_start=start.astype(jnp.float32),
        new_option=need_option.astype(jnp.float32),
        pre_tanh=pre_tanh,
        reward=next_env.reward,
        terminal=next_env.terminated,
        episode_end=episode_end.astype(jnp.float32),
        next_obs=next_env.next_obs,
    )
    option_steps = jnp.where(need_option, 0, state.option_steps) + 1
    episode_return = state.episode_return + next_env.reward
    ends = episode_end.astype(jnp.float32)
    stats, counters = common.observe(state.stats, state.counters, env_state.obs, next_env)
    new_state = state.replace(
        key=key,
        env=next_env,
        option=option,
        episode_start=episode_end,
        option_steps=option_steps,
        episode_return=jnp.where(episode_end, 0.0, episode_return),
        stats=stats,
        counters=counters,
    )
    # An option ends where it terminates at s_t (it ran option_steps) or its episode ends.
    terminated_f = terminated.astype(jnp.float32)
    metrics = {
        **step_sums.step_sums(
            option=option,
            num_options=nets.num_options,
            option_ends=terminated_f + ends,
            option_end_steps=terminated_f * state.option_steps + ends * option_steps,
            episode_ends=ends,
            episode_return=episode_return,
            reward=next_env.reward,
        ),
        "sum/beta": jnp.sum(options.active(beta, state.option) * (1.0 - start)),
        "sum/beta_steps": jnp.sum(1.0 - start.astype(jnp.float32)),
    }
    return new_state, step, metrics


def evaluation_acting(
    params: OptionCriticParams,
    stats: RunningStats,
    nets: OptionCriticNets,
    normalize: bool,
    eval_termination: str,
    greedy: Greedy,
) -> tuple[evaluation_trace.Act, evaluation_trace.End]:
    """The evaluation's `act` and `end` (`evaluation_trace.run_trace`): `greedy` options where
    one is needed, mean actions, terminations by `eval_termination` at s'."""

    def act(obs, option, need_option):
        x = network_inputs(stats, obs, normalize)
        q, _, mu, log_std = nets.apply(params, x)
        option = jnp.where(need_option, greedy(params, x, q), option)
        action = jnp.tanh(options.active_row(mu, option))
        return evaluation_trace.Acted(option, action, mu, log_std, {})

    def beta_at(next_obs):
        return nets.termination.apply(
            params.termination, network_inputs(stats, next_obs, normalize)
        )

    return act, evaluation_trace.end_by_beta(beta_at, eval_termination)


def eval_trace(
    params: OptionCriticParams,
    stats: RunningStats,
    key: jax.Array,
    nets: OptionCriticNets,
    env: Any,
    normalize: bool,
    eval_termination: str,
    greedy: Greedy,
    forced: jax.Array | int = evaluation_trace.NOT_FORCED,
) -> Metrics:
    """`env.num_envs` evaluation episodes, first episode of each env only (`alive`): the acting
    of `evaluation_acting`, or option `forced` alone (`evaluation_trace.run_trace`).

    Returns the per-step [T, N] arrays of `evaluation_trace.run_trace`, so that
    `evaluation_trace.summarize_trace` reports options the same way for every algorithm.
    """
    act, end = evaluation_acting(params, stats, nets, normalize, eval_termination, greedy)
    return evaluation_trace.run_trace(key, env, act, end, forced=forced)
