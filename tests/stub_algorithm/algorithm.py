"""The stub's `Algorithm`: a seed's state, its training chunk, trace and acting.

Each env step, every env acts with a uniformly drawn option w: a = mean_w + SIGMA * noise. One
REINFORCE step of Adam (skipped where not finite, as every algorithm skips it) moves the means
towards the actions that beat the option's value, and the value is a running mean of the option's
rewards. A chunk then pushes its mean reward into `history`. Evaluation acts greedily: the option
of highest value, its mean action; every option ends with probability BETA.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax

from soc_jax import evaluation_trace, normalization
from soc_jax.algorithm import Acting, Algorithm, acting_from_trace, counter_metrics
from soc_jax.algos import common, nonfinite
from soc_jax.config import Config
from soc_jax.evaluation_trace import Acted
from soc_jax.types import ActingParts, Counters, Metrics, RunningStats

SIGMA = 0.3  # exploration noise of the training actions
BETA = 0.5  # every option's termination probability
VALUE_RATE = 0.1  # of the values' running mean


class StubNets(NamedTuple):
    """The sizes `Algorithm.agent` reports (a loaded policy reads them)."""

    observation_size: int
    action_size: int
    num_options: int


@flax.struct.dataclass
class StubParams:
    mean: jax.Array  # [K, A] each option's mean action
    value: jax.Array  # [K] each option's running mean reward


@flax.struct.dataclass
class StubState:
    params: StubParams
    opt: optax.OptState  # Adam's, of params.mean
    stats: RunningStats  # of the observations
    env: Any  # envs.EnvState, leading [num_envs]
    history: jax.Array  # [history] the mean reward of the latest chunks, newest first
    key: jax.Array
    counters: Counters
    # [0]: a leaf without data, as MJX env states have many. Nothing of it is stored: a restore
    # takes it from its template, and must still place the state as a fresh one is placed.
    empty: jax.Array


def _tx(cfg: Config) -> optax.GradientTransformation:
    return optax.adam(cfg.algo_section.step_size)


def init_state(key: jax.Array, nets: StubNets, env: Any, cfg: Config) -> StubState:
    k_params, k_env, k_state = jax.random.split(key, 3)
    mean = 0.5 * jax.random.normal(k_params, (nets.num_options, nets.action_size))
    return StubState(
        params=StubParams(mean=mean, value=jnp.zeros(nets.num_options)),
        opt=_tx(cfg).init(mean),
        stats=normalization.init_stats(nets.observation_size),
        env=env.reset(k_env),
        history=jnp.zeros(cfg.algo_section.history),
        key=k_state,
        counters=Counters.zeros(),
        empty=jnp.zeros(0),
    )


def policy_loss(mean, action, option, advantage) -> jax.Array:
    """REINFORCE of the Gaussian means: -E[advantage * log pi(a | w)], up to a constant."""
    log_prob = -0.5 * jnp.sum(jnp.square((action - mean[option]) / SIGMA), axis=-1)
    return -jnp.mean(advantage * log_prob)


def env_step(state: StubState, nets: StubNets, env: Any, cfg: Config):
    key, k_option, k_noise, k_env = jax.random.split(state.key, 4)
    n, k = env.num_envs, nets.num_options
    obs = state.env.obs
    option = jax.random.randint(k_option, (n,), 0, k, jnp.int32)
    noise = jax.random.normal(k_noise, (n, nets.action_size))
    action = jnp.clip(state.params.mean[option] + SIGMA * noise, -1.0, 1.0)
    next_env = env.step(state.env, action, k_env)
    reward = next_env.reward
    advantage = reward - state.params.value[option]
    # `policy_loss` is looked up here, at trace time, so a test may poison it.
    loss, grads = jax.value_and_grad(policy_loss)(state.params.mean, action, option, advantage)
    mean, opt, finite = nonfinite.apply_if_finite(
        _tx(cfg), loss, grads, state.opt, state.params.mean
    )
    one_hot = jax.nn.one_hot(option, k)  # [N, K]
    counts = jnp.sum(one_hot, axis=0)
    option_reward = jnp.sum(one_hot * reward[:, None], axis=0) / jnp.maximum(counts, 1.0)
    value = state.params.value + VALUE_RATE * (counts > 0) * (option_reward - state.params.value)
    value = jnp.where(finite, value, state.params.value)
    counters = nonfinite.count_skips(state.counters, finite).replace(
        env_steps=state.counters.env_steps + n,
        nonfinite_env_resets=state.counters.nonfinite_env_resets
        + jnp.sum(next_env.nonfinite).astype(jnp.int32),
    )
    state = state.replace(
        params=StubParams(mean=mean, value=value),
        opt=opt,
        stats=normalization.update_stats(state.stats, obs),
        env=next_env,
        key=key,
        counters=counters,
    )
    return state, {"reward": jnp.mean(reward), "loss": loss, "skipped": 1.0 - finite}


def chunk(state: StubState, steps_done: jax.Array, nets: StubNets, env: Any, cfg: Config):
    del steps_done  # no schedule: every chunk does the same work
    state, steps = jax.lax.scan(
        lambda s, _: env_step(s, nets, env, cfg), state, None, cfg.iterations_per_chunk
    )
    reward = jnp.mean(steps["reward"])
    history = jnp.concatenate([reward[None], state.history[:-1]])
    return state.replace(history=history), {
        "train/reward_per_step": reward,
        "loss/policy": jnp.mean(steps["loss"]),
        "nonfinite/policy": jnp.sum(steps["skipped"]),
        "stub/history_mean": jnp.mean(history),
        "count/updates": jnp.asarray(cfg.iterations_per_chunk, jnp.float32),
        **counter_metrics(state.counters),
    }


def evaluation_acting(params: StubParams, mode: str):
    """The `act` and `end` of the evaluation (`evaluation_trace.run_trace`)."""
    k, a = params.mean.shape

    def act(obs, option, need_option):
        del obs
        greedy = jnp.full(option.shape, jnp.argmax(params.value), jnp.int32)
        option = jnp.where(need_option, greedy, option)
        mu = jnp.broadcast_to(params.mean, (option.shape[0], k, a))
        log_std = jnp.full(mu.shape, jnp.log(SIGMA))
        return Acted(option, jnp.clip(params.mean[option], -1.0, 1.0), mu, log_std, {})

    end = evaluation_trace.end_by_beta(
        lambda next_obs: jnp.full((next_obs.shape[0], k), BETA), mode
    )
    return act, end


def trace(
    state: StubState | ActingParts, key: jax.Array, forced: jax.Array, eval_env: Any, cfg: Config
) -> Metrics:
    act, end = evaluation_acting(state.params, cfg.eval_termination)
    return evaluation_trace.run_trace(key, eval_env, act, end, forced=forced)


def acting(parts: ActingParts, deterministic: bool, cfg: Config) -> Acting | None:
    if not deterministic:
        return None
    act, end = evaluation_acting(parts.params, cfg.eval_termination)
    return acting_from_trace(act, end)


def make_stub(cfg: Config, env: Any, eval_env: Any) -> Algorithm:
    nets = StubNets(env.observation_size, env.action_size, cfg.num_options)
    return common.assemble(
        cfg,
        nets,
        functools.partial(init_state, nets=nets, env=env, cfg=cfg),
        functools.partial(chunk, nets=nets, env=env, cfg=cfg),
        functools.partial(trace, eval_env=eval_env, cfg=cfg),
        env_axis_fields=("env",),
        acting=functools.partial(acting, cfg=cfg),
    )
