"""AdInfoHRL acting: the gating pi(o | s) = softmax_o Q_1(s, mu_o(s)) re-selects the option every
`option_period` steps, its actor acts with Gaussian noise; and the deterministic evaluation trace
(argmax gating on the same schedule, noiseless actions)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from soc_jax import evaluation_trace, normalization, options, step_sums
from soc_jax.algos import common
from soc_jax.algos.adinfohrl import losses
from soc_jax.algos.adinfohrl.networks import AdInfoHRLNets, AdInfoHRLParams
from soc_jax.algos.adinfohrl.types import AdInfoHRLState, Step
from soc_jax.types import Metrics, RunningStats


def network_inputs(stats: RunningStats, obs: jax.Array, normalize: bool) -> jax.Array:
    return normalization.normalize(stats, obs) if normalize else obs


def _actions_and_values(nets: AdInfoHRLNets, params: AdInfoHRLParams, x: jax.Array, critic):
    mu = nets.actor.apply(params.actor, x)
    x_per_option = jnp.broadcast_to(x[:, None, :], mu.shape[:2] + x.shape[-1:])
    return mu, critic(params.critic, x_per_option, mu)


def option_actions_and_values(
    nets: AdInfoHRLNets, params: AdInfoHRLParams, x: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """(mu_o(s) [B, K, A], Q_i(s, mu_o(s)) [2, B, K]) at inputs x [B, S]."""
    return _actions_and_values(nets, params, x, nets.critic.apply)


def option_actions_and_gating_values(
    nets: AdInfoHRLNets, params: AdInfoHRLParams, x: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """(mu_o(s) [B, K, A], Q_1(s, mu_o(s)) [B, K]): what the gating reads, without Q_2."""
    return _actions_and_values(nets, params, x, nets.first_critic)


def reselect(age: jax.Array) -> jax.Array:
    """Where the option is chosen afresh: at an episode's start and every period after."""
    return age == 0


def next_age(age: jax.Array, episode_end: jax.Array, period: int) -> jax.Array:
    return jnp.where(episode_end, 0, (age + 1) % period)


def env_step(
    state: AdInfoHRLState,
    random_phase: jax.Array,
    nets: AdInfoHRLNets,
    env: Any,
    section: Any,
    normalize: bool,
) -> tuple[AdInfoHRLState, Step, Metrics]:
    """Select options where due (sampled from the gating), act, step the envs. In the random
    phase (shared by all seeds) the actions are uniform and the options uniform draws."""
    key, k_option, k_noise, k_uniform, k_env = jax.random.split(state.key, 5)
    env_state = state.env
    n, a, k = env_state.obs.shape[0], nets.action_size, nets.num_options
    x = network_inputs(state.stats, env_state.obs, normalize)
    mu, q1 = option_actions_and_gating_values(nets, state.params, x)
    log_pi = losses.gating_log_probs(q1)
    logits = jnp.where(random_phase, jnp.zeros_like(log_pi), log_pi)
    fresh = jax.random.categorical(k_option, logits, axis=-1).astype(jnp.int32)
    select = reselect(state.option_age)
    option = jnp.where(select, fresh, state.option)
    # b(a | s) is the exploration Gaussian times pi(o | s) of the option where it was chosen.
    option_log_prob = jnp.where(select, options.active(log_pi, fresh), state.option_log_prob)
    noise = section.exploration_noise * jax.random.normal(k_noise, (n, a))
    policy_action = jnp.clip(options.active_row(mu, option) + noise, -1.0, 1.0)
    uniform = jax.random.uniform(k_uniform, (n, a), minval=-1.0, maxval=1.0)
    action = jnp.where(random_phase, uniform, policy_action)
    log_behaviour = jnp.where(
        random_phase,
        -a * math.log(2.0),
        losses.gaussian_log_density(noise, section.exploration_noise) + option_log_prob,
    )
    next_env = env.step(env_state, action, k_env)

    episode_end = (next_env.terminated + next_env.truncated + next_env.nonfinite) > 0
    step = Step(
        obs=env_state.obs,
        action=action,
        reward=next_env.reward,
        terminal=next_env.terminated,
        next_obs=next_env.next_obs,
        log_behaviour=log_behaviour,
    )
    age = next_age(state.option_age, episode_end, section.option_period)
    option_end = (age == 0).astype(jnp.float32)  # re-selected at s' or the episode ended
    ends = episode_end.astype(jnp.float32)
    episode_return = state.episode_return + next_env.reward
    stats, counters = common.observe(state.stats, state.counters, env_state.obs, next_env)
    new_state = state.replace(
        key=key,
        env=next_env,
        option=option,
        option_log_prob=option_log_prob,
        option_age=age,
        episode_return=jnp.where(episode_end, 0.0, episode_return),
        stats=stats,
        counters=counters,
    )
    metrics = step_sums.step_sums(
        option=option,
        num_options=k,
        option_ends=option_end,
        option_end_steps=option_end * (state.option_age + 1),
        episode_ends=ends,
        episode_return=episode_return,
        reward=next_env.reward,
    )
    return new_state, step, metrics


def evaluation_acting(
    params: AdInfoHRLParams,
    stats: RunningStats,
    nets: AdInfoHRLNets,
    normalize: bool,
    option_period: int,
    exploration_noise: float,
) -> tuple[evaluation_trace.Act, evaluation_trace.End, Callable[[int], jax.Array]]:
    """The evaluation's `act`, `end` and the initial memory of `end` for a number of envs
    (`evaluation_trace.run_trace`): argmax gating every `option_period` steps, noiseless
    actions. `beta` is the schedule's termination at s' (1 where the option is due for
    re-selection, else 0); the Gaussians distinctness compares are the options' exploration
    Gaussians N(mu_o(s), noise^2)."""
    log_std = math.log(max(exploration_noise, 1e-6))

    def act(obs, option, need_option):
        # The runner needs an option where the schedule ended one or the episode ended: exactly
        # where `reselect` of the age `end` carries holds.
        x = network_inputs(stats, obs, normalize)
        mu, q1 = option_actions_and_gating_values(nets, params, x)
        greedy = jnp.argmax(q1, axis=-1).astype(jnp.int32)
        option = jnp.where(need_option, greedy, option)
        extras = {"option_entropy": losses.entropy(jax.nn.softmax(q1, axis=-1))}
        return evaluation_trace.Acted(
            option, options.active_row(mu, option), mu, jnp.full_like(mu, log_std), extras
        )

    def end(age, next_obs, option, done, key):
        del next_obs, option, key  # the schedule reads only the age
        due = (age + 1) % option_period == 0
        return due.astype(jnp.float32), due, next_age(age, done, option_period)

    def initial_age(num_envs: int) -> jax.Array:
        return jnp.zeros(num_envs, jnp.int32)

    return act, end, initial_age


def eval_trace(
    params: AdInfoHRLParams,
    stats: RunningStats,
    key: jax.Array,
    nets: AdInfoHRLNets,
    env: Any,
    normalize: bool,
    option_period: int,
    exploration_noise: float,
    forced: jax.Array | int = evaluation_trace.NOT_FORCED,
) -> Metrics:
    """`env.num_envs` evaluation episodes, first episode of each env only (`alive`): the acting
    of `evaluation_acting`, or option `forced` alone (`evaluation_trace.run_trace`).

    Returns the per-step [T, N] arrays of `evaluation_trace.run_trace`, so that
    `evaluation_trace.summarize_trace` reports options the same way.
    """
    act, end, initial_age = evaluation_acting(
        params, stats, nets, normalize, option_period, exploration_noise
    )
    return evaluation_trace.run_trace(
        key, env, act, end, initial_age(env.num_envs), end_draws=False, forced=forced
    )
