"""Tests for envs: the Brax suite on MJX, and the wrapper's time limit, auto-reset and guards.

Compiling a Brax env on MJX takes 20-45 s on 2 CPU cores, so each env's reset and step are
compiled once per module, together, as one jitted reset + `lax.scan` rollout.
"""

import dataclasses
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs

BRAX_ENVS = ("ant", "hopper", "walker2d", "halfcheetah", "reacher")
NUM_ENVS = 4
STEPS = 100
SHORT_EPISODE = 5
HOPPER_RESET_NOISE = 5e-3  # Brax hopper: uniform(-0.005, 0.005) on every q and qd at reset


@pytest.fixture(autouse=True, scope="module")
def _check_key_reuse():
    with jax.debug_key_reuse(True):
        yield


def _make_rollout(env: envs.Env):
    """jit((key, actions [T, N, A]) -> (reset state, per-step states [T, N, ...])), no `inner`."""

    def rollout(key, actions):
        k_reset, k_steps = jax.random.split(key)
        state = env.reset(k_reset)

        def body(state, xs):
            state = env.step(state, *xs)
            return state, state.replace(inner=None)

        step_keys = jax.random.split(k_steps, actions.shape[0])
        _, steps = jax.lax.scan(body, state, (actions, step_keys))
        return state.replace(inner=None), steps

    return jax.jit(rollout)


def _run(env: envs.Env, actions: jax.Array) -> types.SimpleNamespace:
    rollout = _make_rollout(env)
    first, steps = jax.device_get(rollout(jax.random.key(0), actions))
    return types.SimpleNamespace(
        env=env, rollout=rollout, actions=actions, first=first, steps=steps
    )


def _random_actions(env: envs.Env, steps: int) -> jax.Array:
    shape = (steps, env.num_envs, env.action_size)
    return jax.random.uniform(jax.random.key(123), shape, minval=-1.0, maxval=1.0)


@pytest.fixture(scope="module", params=BRAX_ENVS)
def mjx_run(request) -> types.SimpleNamespace:
    """100 random steps of a batch of 4, on the default (MJX) backend, default time limit."""
    env = envs.make_env(request.param, num_envs=NUM_ENVS)
    return _run(env, _random_actions(env, STEPS))


@pytest.fixture(scope="module")
def short_hopper() -> types.SimpleNamespace:
    """Hopper on the cheap `spring` backend with 5-step episodes and zero torques: it never falls
    within 5 steps, so every episode ends by truncation."""
    env = envs.make_env("hopper", backend="spring", episode_length=SHORT_EPISODE, num_envs=3)
    return _run(env, jnp.zeros((3 * SHORT_EPISODE - 1, env.num_envs, env.action_size)))


def _previous_episode_step(run: types.SimpleNamespace) -> np.ndarray:
    """[T, N] the episode_step each step started from."""
    return np.concatenate([run.first.episode_step[None], run.steps.episode_step[:-1]])


def test_brax_env_builds_on_mjx_with_documented_sizes(mjx_run):
    env, info = mjx_run.env, envs.ENV_INFO[mjx_run.env.name]
    assert (env.backend, env.num_envs, env.episode_length) == ("mjx", NUM_ENVS, 1000)
    assert env.observation_size == info["observation_size"]
    assert env.action_size == info["action_size"]
    assert isinstance(env.observation_size, int) and isinstance(env.action_size, int)
    assert mjx_run.first.obs.shape == (NUM_ENVS, env.observation_size)
    assert mjx_run.steps.obs.shape == (STEPS, NUM_ENVS, env.observation_size)
    assert mjx_run.steps.next_obs.dtype == np.float32 and mjx_run.steps.reward.dtype == np.float32
    assert mjx_run.steps.episode_step.dtype == np.int32


def test_reset_state_is_a_fresh_start(mjx_run):
    first = mjx_run.first
    np.testing.assert_array_equal(first.obs, first.next_obs)
    for flag in (first.reward, first.terminated, first.truncated, first.nonfinite):
        np.testing.assert_array_equal(flag, 0)
    np.testing.assert_array_equal(first.episode_step, 0)
    assert not np.allclose(first.obs[0], first.obs[1])  # each env draws its own initial state


def test_random_steps_are_finite(mjx_run):
    steps = mjx_run.steps
    assert np.isfinite(steps.obs).all() and np.isfinite(steps.next_obs).all()
    assert np.isfinite(steps.reward).all()
    np.testing.assert_array_equal(steps.nonfinite, 0)


def test_episode_bookkeeping(mjx_run):
    steps, name = mjx_run.steps, mjx_run.env.name
    for flag in (steps.terminated, steps.truncated):
        assert set(np.unique(flag)) <= {0.0, 1.0}
    ended = (steps.terminated + steps.truncated + steps.nonfinite) > 0
    expected = np.where(ended, 0, _previous_episode_step(mjx_run) + 1)
    np.testing.assert_array_equal(steps.episode_step, expected)
    np.testing.assert_array_equal(steps.truncated, 0)  # 100 steps < the 1000-step limit
    np.testing.assert_array_equal(steps.obs[~ended], steps.next_obs[~ended])
    # After a termination the env starts over, away from the state it fell into.
    assert (np.abs(steps.obs - steps.next_obs).max(axis=-1)[ended] > 1e-3).all()
    if not envs.ENV_INFO[name]["terminates"]:
        np.testing.assert_array_equal(steps.terminated, 0)
    if name == "hopper":  # random torques topple it within 100 steps (0.8 s)
        assert steps.terminated.sum() > 0


def test_same_key_same_trajectory_other_key_differs(mjx_run):
    again = jax.device_get(mjx_run.rollout(jax.random.key(0), mjx_run.actions)[1])
    other = jax.device_get(mjx_run.rollout(jax.random.key(1), mjx_run.actions)[1])
    for a, b in zip(jax.tree.leaves(mjx_run.steps), jax.tree.leaves(again), strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.allclose(mjx_run.steps.next_obs, other.next_obs)


def test_truncates_exactly_at_episode_length(short_hopper):
    steps = short_hopper.steps
    t = np.arange(steps.reward.shape[0])[:, None]  # [T, 1]
    at_limit = ((t + 1) % SHORT_EPISODE == 0).astype(np.float32)
    np.testing.assert_array_equal(steps.truncated, np.broadcast_to(at_limit, steps.truncated.shape))
    np.testing.assert_array_equal(steps.terminated, 0)  # the time limit alone never terminates
    episode_step = np.broadcast_to((t + 1) % SHORT_EPISODE, steps.episode_step.shape)
    np.testing.assert_array_equal(steps.episode_step, episode_step)
    assert (steps.reward > 0.9).all()  # still healthy: about +1 per step, not 0


def test_auto_reset_draws_a_fresh_initial_state(short_hopper):
    first, steps = short_hopper.first, short_hopper.steps
    ends = np.flatnonzero(steps.truncated[:, 0])  # steps 4 and 9
    for t in ends:
        # A plausible start: within the reset noise of another initial state ...
        assert np.abs(steps.obs[t] - first.obs).max() <= 2 * HOPPER_RESET_NOISE + 1e-5
        # ... unlike the state the episode reached (it has been falling for 5 steps) ...
        assert (np.abs(steps.next_obs[t] - first.obs).max(axis=-1) > 2 * HOPPER_RESET_NOISE).all()
        # ... and a new draw, not a cached first state as in Brax's AutoResetWrapper.
        assert (np.abs(steps.obs[t] - first.obs).max(axis=-1) > 0).all()
        # The physics state was reset too: the next step continues from the fresh obs.
        jump = np.abs(steps.next_obs[t + 1] - steps.obs[t]).max()
        assert jump < np.abs(steps.next_obs[t + 1] - steps.next_obs[t]).max()
    assert not np.allclose(steps.obs[ends[0]], steps.obs[ends[1]])


def test_short_hopper_same_key_same_trajectory(short_hopper):
    again = jax.device_get(short_hopper.rollout(jax.random.key(0), short_hopper.actions)[1])
    other = jax.device_get(short_hopper.rollout(jax.random.key(7), short_hopper.actions)[1])
    np.testing.assert_array_equal(short_hopper.steps.obs, again.obs)
    assert not np.allclose(short_hopper.steps.obs, other.obs)


@dataclasses.dataclass(frozen=True)
class _BlowUpCore:
    """A stand-in core whose physics returns NaNs (and a NaN-driven done) when action > 0.5."""

    def reset(self, key):
        obs = jax.random.uniform(key, (2,))
        return {"position": obs}, obs

    def step(self, inner, action):
        blown = action[0] > 0.5
        position = jnp.where(blown, jnp.nan, inner["position"] + 1.0)
        return {"position": position}, position, jnp.where(blown, jnp.nan, 1.0), blown


def _blow_up_env(num_envs: int = 3, episode_length: int = 100) -> envs.Env:
    return envs.Env("blowup", "none", 2, 1, episode_length, num_envs, _BlowUpCore())


def test_nonfinite_physics_is_reset_and_never_leaks():
    env = _blow_up_env()
    state = jax.jit(env.reset)(jax.random.key(0))
    step = jax.jit(env.step)
    state = step(state, jnp.zeros((3, 1)), jax.random.key(1))
    before = state.obs
    state = step(state, jnp.array([[0.0], [1.0], [0.0]]), jax.random.key(2))
    np.testing.assert_array_equal(state.nonfinite, [0, 1, 0])
    np.testing.assert_array_equal(state.terminated, 0)  # the NaN-driven done bit is ignored
    np.testing.assert_array_equal(state.truncated, 0)
    np.testing.assert_array_equal(state.reward, [1, 0, 1])
    np.testing.assert_array_equal(state.next_obs[1], before[1])  # s' = the obs it started from
    np.testing.assert_array_equal(state.episode_step, [2, 0, 2])
    assert np.isfinite(state.obs).all() and np.isfinite(state.inner["position"]).all()
    assert ((state.obs[1] >= 0) & (state.obs[1] < 1)).all()  # a fresh initial obs
    np.testing.assert_array_equal(state.obs[[0, 2]], before[[0, 2]] + 1.0)


def test_nonfinite_on_the_last_step_is_also_truncated():
    env = _blow_up_env(episode_length=1)
    action = jnp.array([[1.0], [0.0], [0.0]])
    state = env.step(env.reset(jax.random.key(0)), action, jax.random.key(1))
    np.testing.assert_array_equal(state.nonfinite, [1, 0, 0])
    np.testing.assert_array_equal(state.truncated, [1, 1, 1])
    np.testing.assert_array_equal(state.episode_step, 0)


def test_vmaps_over_seeds():
    env = _blow_up_env(episode_length=2)
    seeds = jax.random.split(jax.random.key(0), 2)
    state = jax.jit(jax.vmap(env.reset))(seeds)
    step = jax.jit(jax.vmap(env.step, in_axes=(0, None, 0)))
    state = step(state, jnp.zeros((3, 1)), jax.random.split(jax.random.key(1), 2))
    state = step(state, jnp.zeros((3, 1)), jax.random.split(jax.random.key(2), 2))
    assert state.obs.shape == (2, 3, 2) and state.truncated.shape == (2, 3)
    np.testing.assert_array_equal(state.truncated, 1)
    assert not np.allclose(state.obs[0], state.obs[1])  # seeds reset to different states


def test_env_is_usable_as_a_static_argument():
    env = _blow_up_env()
    reset = jax.jit(lambda env, key: env.reset(key), static_argnums=0)
    assert reset(env, jax.random.key(0)).obs.shape == (3, 2)


@pytest.mark.parametrize(
    "kwargs, bad",
    [
        ({"name": "humanoid"}, "'humanoid'"),
        ({"name": "hopper", "backend": "warp"}, "'warp'"),
        ({"name": "hopper", "num_envs": 0}, "num_envs"),
        ({"name": "hopper", "episode_length": 0}, "episode_length"),
    ],
)
def test_bad_arguments_raise_value_error(kwargs, bad):
    with pytest.raises(ValueError, match=bad) as error:
        envs.make_env(**kwargs)
    if "backend" in kwargs:
        assert all(b in str(error.value) for b in envs.ENV_INFO["hopper"]["backends"])
    elif "num_envs" not in kwargs and "episode_length" not in kwargs:
        assert all(name in str(error.value) for name in envs.ENV_NAMES)


def test_env_names_and_info_agree():
    assert envs.ENV_NAMES == BRAX_ENVS + ("bandit", "chain")
    assert set(envs.ENV_INFO) == set(envs.ENV_NAMES)
    for name in BRAX_ENVS:
        assert envs.ENV_INFO[name]["backends"] == ("mjx", "generalized", "positional", "spring")
