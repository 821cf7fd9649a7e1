"""Tests for envs: the Brax suite on MJX, and the wrapper's time limit, auto-reset and guards.

Compiling a Brax env on MJX takes 30-60 s on 2 CPU cores, so each env is compiled once per module,
as one jitted reset + `lax.scan` rollout, and every Brax check reads that one rollout. The default
suite rolls out hopper (it terminates, with reset noise); ant, walker2d, halfcheetah and reacher
(which never terminates, and whose reward has a formula) are traced for their sizes, and rolled
out only under `make test-all` (marker `slow`); test_probe.py covers the time limit of an env
that does not terminate. The wrapper's corner cases use a tiny stand-in core instead.
"""

import dataclasses
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs

BRAX_ENVS = ("ant", "hopper", "walker2d", "halfcheetah", "reacher")
ROLLOUT_ENVS = [
    name if name == "hopper" else pytest.param(name, marks=pytest.mark.slow) for name in BRAX_ENVS
]
NUM_ENVS = 4
STEPS = 100
EPISODE_LENGTH = 25  # short, so that the 100 steps cross several time limits
# Brax hopper and walker2d add uniform(-0.005, 0.005) noise to every q and qd at reset, and their
# obs are (z, joint angles, clipped qd): two initial obs differ by at most 0.01 in each entry.
RESET_NOISE = {"hopper": 5e-3, "walker2d": 5e-3}
NUM_POSITIONS = {"hopper": 5, "walker2d": 8}  # leading obs entries that are positions


@pytest.fixture(autouse=True, scope="module")
def _check_key_reuse():
    with jax.debug_key_reuse(True):
        yield


def _make_rollout(env: envs.Env):
    """jit((key, actions [T, N, A]) -> (reset state, per-step states [T, N, ...], the reset obs
    of another key)), no `inner`."""

    def rollout(key, actions):
        k_reset, k_steps, k_other = jax.random.split(key, 3)
        state = env.reset(k_reset)

        def body(state, xs):
            state = env.step(state, *xs)
            return state, state.replace(inner=None)

        step_keys = jax.random.split(k_steps, actions.shape[0])
        _, steps = jax.lax.scan(body, state, (actions, step_keys))
        return state.replace(inner=None), steps, env.reset(k_other).obs

    return jax.jit(rollout)


@pytest.fixture(scope="module", params=ROLLOUT_ENVS)
def mjx_run(request) -> types.SimpleNamespace:
    """100 uniform random steps of a batch of 4 on the default (MJX) backend, compiled once."""
    env = envs.make_env(request.param, episode_length=EPISODE_LENGTH, num_envs=NUM_ENVS)
    shape = (STEPS, NUM_ENVS, env.action_size)
    actions = jax.random.uniform(jax.random.key(123), shape, minval=-1.0, maxval=1.0)
    first, steps, other_obs = jax.device_get(_make_rollout(env)(jax.random.key(0), actions))
    return types.SimpleNamespace(
        env=env, actions=np.asarray(actions), first=first, steps=steps, other_obs=other_obs
    )


def _ended(steps) -> np.ndarray:
    return (steps.terminated + steps.truncated + steps.nonfinite) > 0  # [T, N]


@pytest.mark.parametrize("name", BRAX_ENVS)
def test_brax_env_builds_on_mjx_with_documented_sizes(name):
    """Every tuned env builds on MJX with the sizes ENV_INFO states (its reset is traced for the
    observation size, not compiled: seconds per env)."""
    env, info = (
        envs.make_env(name, episode_length=EPISODE_LENGTH, num_envs=NUM_ENVS),
        envs.ENV_INFO[name],
    )
    assert (env.backend, env.num_envs, env.episode_length) == ("mjx", NUM_ENVS, EPISODE_LENGTH)
    assert env.observation_size == info["observation_size"]
    assert env.action_size == info["action_size"]
    assert isinstance(env.observation_size, int) and isinstance(env.action_size, int)


def test_a_rollout_has_the_documented_shapes(mjx_run):
    env = mjx_run.env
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


def test_random_steps_move_every_env_and_trip_no_guard(mjx_run):
    """Every step of random torques in [-1, 1] moves the obs it started from, and none of the
    physics is flagged non-finite; reacher's reward is Brax's, minus the tip's distance to the
    target (obs[-3:] of s') and the control cost sum a^2, so never above 0."""
    first, steps, name = mjx_run.first, mjx_run.steps, mjx_run.env.name
    np.testing.assert_array_equal(steps.nonfinite, 0)
    started = np.concatenate([first.obs[None], steps.obs[:-1]])  # [T, N, O]
    assert (np.abs(steps.next_obs - started).max(axis=-1) > 1e-6).all()
    if name == "reacher":
        distance = np.linalg.norm(steps.next_obs[..., -3:], axis=-1)
        expected = -distance - np.sum(mjx_run.actions**2, axis=-1)
        np.testing.assert_allclose(steps.reward, expected, rtol=1e-5, atol=1e-6)
        assert (steps.reward < 0).all()


def test_time_limit_truncates_and_never_terminates(mjx_run):
    steps, name = mjx_run.steps, mjx_run.env.name
    for flag in (steps.terminated, steps.truncated):
        assert set(np.unique(flag)) <= {0.0, 1.0}
    before = np.concatenate([mjx_run.first.episode_step[None], steps.episode_step[:-1]])  # [T, N]
    at_limit = before + 1 == EPISODE_LENGTH
    np.testing.assert_array_equal(steps.truncated, at_limit & (steps.terminated == 0))
    np.testing.assert_array_equal(steps.episode_step, np.where(_ended(steps), 0, before + 1))
    if not envs.ENV_INFO[name]["terminates"]:  # so every episode is cut at exactly 25 steps
        np.testing.assert_array_equal(steps.terminated, 0)
        t = np.arange(STEPS)[:, None]
        expected = np.broadcast_to((t + 1) % EPISODE_LENGTH == 0, steps.truncated.shape)
        np.testing.assert_array_equal(steps.truncated, expected)
    if name == "hopper":  # random torques topple some hoppers within 25 steps (0.2 s)
        assert steps.terminated.sum() > 0


def test_auto_reset_draws_a_fresh_initial_state(mjx_run):
    first, steps, name = mjx_run.first, mjx_run.steps, mjx_run.env.name
    ended = _ended(steps)
    assert ended.any()
    np.testing.assert_array_equal(steps.obs[~ended], steps.next_obs[~ended])
    # The new episode's first obs is not where the old one stopped, nor a cached first state (as
    # Brax's AutoResetWrapper would give), and two resets of the same env differ.
    moved = np.abs(steps.obs - steps.next_obs).max(axis=-1)  # [T, N]
    assert (moved[ended] > 1e-3).all()
    t_end, n_end = np.nonzero(ended)
    assert (np.abs(steps.obs[t_end, n_end] - first.obs[n_end]).max(axis=-1) > 0).all()
    assert len(np.unique(steps.obs[t_end, n_end], axis=0)) == len(t_end)
    if name in RESET_NOISE:
        # A plausible start: within the reset noise of another initial state, which the state an
        # episode ended in is not.
        bound = 2 * RESET_NOISE[name] + 1e-5
        assert np.abs(steps.obs[t_end, n_end][:, None] - first.obs[None]).max() <= bound
        assert (np.abs(steps.next_obs[t_end, n_end] - first.obs[n_end]).max(axis=-1) > bound).all()
        # The physics was reset too: the next step moves on from the fresh obs' positions, not
        # from where the episode ended.
        keep = t_end + 1 < STEPS
        t, n, p = t_end[keep], n_end[keep], NUM_POSITIONS[name]
        after = steps.next_obs[t + 1, n, :p]
        from_fresh = np.abs(after - steps.obs[t, n, :p]).max(axis=-1)
        from_old = np.abs(after - steps.next_obs[t, n, :p]).max(axis=-1)
        assert (from_fresh < from_old).all()


def test_another_key_draws_other_initial_states(mjx_run):
    """The reset key seeds every env's initial state: another key's reset differs in every env,
    within the reset noise where it is known."""
    first, other, name = mjx_run.first.obs, mjx_run.other_obs, mjx_run.env.name
    assert other.shape == first.shape
    assert (np.abs(other - first).max(axis=-1) > 0).all()
    if name in RESET_NOISE:
        assert np.abs(other - first).max() <= 2 * RESET_NOISE[name] + 1e-5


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
    before = np.asarray(state.obs)
    state = step(state, jnp.array([[0.0], [1.0], [0.0]]), jax.random.key(2))
    np.testing.assert_array_equal(state.nonfinite, [0, 1, 0])
    np.testing.assert_array_equal(state.terminated, 0)  # the NaN-driven done bit is ignored
    np.testing.assert_array_equal(state.truncated, 0)
    np.testing.assert_array_equal(state.reward, [1, 0, 1])
    np.testing.assert_array_equal(state.next_obs[1], before[1])  # s' = the obs it started from
    np.testing.assert_array_equal(state.episode_step, [2, 0, 2])
    assert np.isfinite(state.obs).all() and np.isfinite(state.inner["position"]).all()
    assert ((state.obs[1] >= 0) & (state.obs[1] < 1)).all()  # a fresh initial obs
    np.testing.assert_array_equal(np.asarray(state.obs)[[0, 2]], before[[0, 2]] + 1.0)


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
        ({"name": "pong"}, "'pong'"),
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
    assert envs.ENV_NAMES[:5] == envs.TUNED_ENVS and set(envs.TUNED_ENVS) == set(BRAX_ENVS)
    dmc = tuple(envs.names.DMC_ENVS)  # MuJoCo Playground's (tests/test_playground.py)
    assert envs.ENV_NAMES[-len(dmc) - 2 :] == (*envs.PROBE_ENVS, *dmc)
    assert envs.PROBE_ENVS == ("bandit", "chain")
    assert set(envs.ENV_NAMES) == set(envs.BRAX_ENVS) | set(envs.PROBE_ENVS) | set(dmc)
    assert list(envs.ENV_INFO) == list(envs.ENV_NAMES)
    for name in envs.BRAX_ENVS:
        every = ("mjx", "generalized", "positional", "spring")
        expected = ("generalized",) if name == "swimmer" else every
        assert envs.ENV_INFO[name]["backends"] == expected


def test_static_env_list_is_brax_registry():
    """`envs.names` spells Brax's registry out so that `soc_jax.config` need not import Brax."""
    from brax import envs as brax_envs

    assert sorted(envs.BRAX_ENVS) == sorted(brax_envs._envs)


@pytest.mark.parametrize(
    "given, expected", [("Hopper", "hopper"), ("HALFCHEETAH", "halfcheetah"), ("chain", "chain")]
)
def test_env_names_match_case_insensitively(given, expected):
    assert envs.canonical_name(given) == expected


@pytest.mark.parametrize(
    "given, hint",
    [
        ("hoper", "did you mean 'hopper'?"),
        (
            "humanoid_standup",
            "did you mean 'humanoidstandup' or 'dmc/humanoid_stand' or 'humanoid'?",
        ),
        ("walker", "did you mean 'walker2d' or 'dmc/walker_run'?"),
    ],
)
def test_unknown_env_names_the_close_matches(given, hint):
    with pytest.raises(ValueError, match=f"env='{given}': unknown env") as error:
        envs.make_env(given)
    message = str(error.value)
    assert hint in message and "choose one of hopper, ant" in message and "pusher" in message


def test_untuned_brax_env_builds_with_sizes_read_from_the_env():
    """Pusher has no entry of documented sizes: they come from the built env, and its reset
    (traced for its shapes, not compiled) agrees."""
    env = envs.make_env("Pusher", backend="spring", episode_length=5, num_envs=2)
    assert env.name == "pusher" and "observation_size" not in envs.ENV_INFO["pusher"]
    assert (env.observation_size, env.action_size) == (23, 7)  # Brax's pusher.xml
    state = jax.eval_shape(env.reset, jax.random.key(0))
    assert state.obs.shape == (2, env.observation_size)
    assert env.action_size == env.core.env.action_size
