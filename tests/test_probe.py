"""Tests for envs.probe: the optimal values hold for the optimal policies, and the flags behave."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import probe

GAMMA = 0.9


@pytest.fixture(autouse=True, scope="module")
def _check_key_reuse():
    with jax.debug_key_reuse(True):
        yield


def _rollout(env: envs.Env, actions: np.ndarray):
    """Resets with key(0), plays `actions` [T] (the same in every env), returns stacked states."""
    actions = jnp.broadcast_to(
        jnp.asarray(actions, jnp.float32)[:, None, None], (len(actions), env.num_envs, 1)
    )

    def body(state, xs):
        state = env.step(state, *xs)
        return state, state

    @jax.jit
    def run(key):
        k_reset, k_steps = jax.random.split(key)
        step_keys = jax.random.split(k_steps, len(actions))
        return jax.lax.scan(body, env.reset(k_reset), (actions, step_keys))[1]

    return jax.device_get(run(jax.random.key(0)))


def _first_episode_return(steps, gamma: float) -> np.ndarray:
    """[N] discounted return of each env's first episode: sum_t gamma^t r_t up to its end."""
    ended = (steps.terminated + steps.truncated + steps.nonfinite) > 0  # [T, N]
    assert ended.any(axis=0).all(), "roll out for longer: some first episode did not end"
    in_first = np.cumsum(ended, axis=0) - ended == 0  # steps up to and including the first end
    discounts = gamma ** np.arange(len(ended))[:, None]
    return (discounts * steps.reward * in_first).sum(axis=0)


@pytest.mark.parametrize("name", ["bandit", "chain"])
def test_probe_sizes_match_env_info_and_backend_is_ignored(name):
    env = envs.make_env(name, backend="spring", num_envs=2)
    info = envs.ENV_INFO[name]
    assert (env.observation_size, env.action_size) == (
        info["observation_size"],
        info["action_size"],
    )
    assert env.backend == "jax" and info["backends"] == ()
    state = env.reset(jax.random.key(0))
    assert state.obs.shape == (2, env.observation_size) and state.obs.dtype == jnp.float32


def test_bandit_optimal_action_earns_the_optimal_value():
    env = envs.make_env("bandit", num_envs=2)
    steps = _rollout(env, [probe.OPTIMAL_ACTION["bandit"]] * 3)
    np.testing.assert_allclose(
        _first_episode_return(steps, GAMMA), probe.optimal_value("bandit", GAMMA)
    )
    np.testing.assert_allclose(steps.reward, 1.0)


def test_bandit_reward_is_the_q_function_and_peaks_at_half():
    env = envs.make_env("bandit", num_envs=1)
    actions = np.array([-1.0, 0.0, 0.25, 0.5, 0.75, 1.0, 3.0])
    steps = _rollout(env, actions)
    # r(a) = 1 - (a - 0.5)^2; actions are clipped to [-1, 1] first, so 3.0 acts as 1.0.
    expected = (
        1.0 - (np.clip(actions, -1, 1) - 0.5) ** 2
    )  # [-1.25, 0.75, 0.9375, 1, 0.9375, 0.75, 0.75]
    np.testing.assert_allclose(steps.reward[:, 0], expected, rtol=1e-6)
    assert (steps.reward[actions != 0.5] < probe.optimal_value("bandit", GAMMA)).all()


def test_bandit_terminates_every_step():
    env = envs.make_env("bandit", episode_length=1, num_envs=2)
    steps = _rollout(env, [0.0, 0.5])
    np.testing.assert_array_equal(steps.terminated, 1)
    np.testing.assert_array_equal(steps.truncated, 0)  # termination wins over the time limit
    np.testing.assert_array_equal(steps.episode_step, 0)
    np.testing.assert_array_equal(steps.obs, 1.0)
    np.testing.assert_array_equal(steps.next_obs, 1.0)


@pytest.mark.parametrize("length", [2, 5, 7])
def test_chain_optimal_policy_earns_the_optimal_value(length):
    env = envs.make_env("chain", num_envs=2, length=length)
    steps = _rollout(env, [probe.OPTIMAL_ACTION["chain"]] * (length + 1))
    value = probe.optimal_value("chain", GAMMA, length=length)
    np.testing.assert_allclose(value, GAMMA ** (length - 2))  # L-1 steps, paid on the last
    np.testing.assert_allclose(_first_episode_return(steps, GAMMA), value, rtol=1e-6)
    np.testing.assert_allclose(steps.reward[: length - 1].sum(axis=0), 1.0)  # undiscounted return


def test_chain_suboptimal_actions_earn_less():
    length = probe.CHAIN_LENGTH
    env = envs.make_env("chain", num_envs=1)
    optimal = probe.optimal_value("chain", GAMMA)
    # Left first (a wall bump at 0), then right: Q*(s0, left) = gamma * V*(s0) = gamma^(L-1).
    steps = _rollout(env, [-1.0] + [1.0] * length)
    np.testing.assert_allclose(_first_episode_return(steps, GAMMA), GAMMA * optimal, rtol=1e-6)
    # Right, left, then right: two wasted steps, gamma^L.
    steps = _rollout(env, [1.0, 0.0] + [1.0] * length)
    np.testing.assert_allclose(_first_episode_return(steps, GAMMA), GAMMA**2 * optimal, rtol=1e-6)


def test_chain_flags_and_observations():
    length = probe.CHAIN_LENGTH
    env = envs.make_env("chain", num_envs=1)
    steps = _rollout(env, [1.0] * (2 * (length - 1)))
    position = np.argmax(steps.next_obs[:, 0], axis=-1)
    np.testing.assert_array_equal(position, [1, 2, 3, 4, 1, 2, 3, 4])
    np.testing.assert_array_equal(steps.terminated[:, 0], [0, 0, 0, 1, 0, 0, 0, 1])
    np.testing.assert_array_equal(steps.reward[:, 0], steps.terminated[:, 0])
    np.testing.assert_array_equal(steps.truncated, 0)
    np.testing.assert_array_equal(steps.episode_step[:, 0], [1, 2, 3, 0, 1, 2, 3, 0])
    np.testing.assert_array_equal(steps.obs[3, 0], np.eye(length)[0])  # back at the start


def test_chain_time_limit_truncates_before_the_end():
    length = probe.CHAIN_LENGTH
    env = envs.make_env("chain", episode_length=length - 2, num_envs=1)
    steps = _rollout(env, [1.0] * (length - 2))
    np.testing.assert_array_equal(steps.truncated[:, 0], [0, 0, 1])
    np.testing.assert_array_equal(steps.terminated, 0)
    np.testing.assert_array_equal(steps.reward, 0)
    # A limit of exactly L-1 steps: the last step terminates, so it is not a truncation.
    env = envs.make_env("chain", episode_length=length - 1, num_envs=1)
    steps = _rollout(env, [1.0] * (length - 1))
    np.testing.assert_array_equal(steps.terminated[:, 0], [0, 0, 0, 1])
    np.testing.assert_array_equal(steps.truncated, 0)


def test_bad_probe_arguments():
    with pytest.raises(ValueError, match="length"):
        envs.make_env("chain", length=1)
    with pytest.raises(ValueError, match="'maze'"):
        probe.optimal_value("maze", GAMMA)
