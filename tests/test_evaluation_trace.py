"""The scan every evaluation trace runs (evaluation_trace.run_trace), on the chain with a
hand-made policy: which steps are alive, where an option ends, when a new one is asked for, and
that the `end`'s memory is carried from step to step."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from soc_jax import evaluation_trace

STEPS = 8
# Env 0 always steps right and reaches the chain's end (position 4) on step t = 3, again on
# t = 7 in its second episode; env 1 always steps left and is truncated at t = 7.
ACTION = jnp.array([[1.0], [-1.0]])
FIRST_EPISODE_DONE = np.array([3, STEPS - 1])


def _act(obs, option, need_option):
    """Counts the options it was asked for: a fresh option is the previous one plus 1."""
    zeros = jnp.zeros((obs.shape[0], 2, 1))
    return evaluation_trace.Acted(
        jnp.where(need_option, option + 1, option), ACTION, zeros, zeros, {}
    )


def _end(always: bool):
    """Ends every option (always) or none; beta reports the step count carried as memory."""

    def end(steps, next_obs, option, done, key):
        assert key is not None  # end_draws: the runner splits the step key for it
        ended = jnp.full(option.shape, always)
        return jnp.broadcast_to(steps, option.shape).astype(jnp.float32), ended, steps + 1

    return end


@pytest.fixture(scope="module")
def traces():
    """The trace of an `end` that always ends the option (True) and of one that never does."""
    env = envs.make_env("chain", num_envs=2, episode_length=STEPS)

    def trace(always: bool):
        run = jax.jit(lambda key: evaluation_trace.run_trace(key, env, _act, _end(always), 0))
        return jax.tree.map(np.asarray, run(jax.random.key(0)))

    return {always: trace(always) for always in (True, False)}


def test_alive_goes_false_exactly_after_the_first_episode_ends(traces):
    t = np.arange(STEPS)[:, None]
    np.testing.assert_array_equal(traces[True]["alive"], t <= FIRST_EPISODE_DONE)
    # The env goes on past its first episode (env 0 reaches the end again on t = 7).
    np.testing.assert_array_equal(traces[True]["reward"][:, 0], (t[:, 0] % 4 == 3))


def test_an_ending_option_ends_on_every_alive_step_but_its_episodes_last(traces):
    t = np.arange(STEPS)[:, None]
    np.testing.assert_array_equal(traces[True]["option_end"], t < FIRST_EPISODE_DONE)
    assert not traces[False]["option_end"].any()


def test_a_new_option_is_asked_for_after_an_option_or_an_episode_ends(traces):
    t = np.arange(STEPS)
    np.testing.assert_array_equal(traces[True]["option"], np.stack([t + 1, t + 1], axis=1))
    # Never ending: once at the start, and again in env 0's second episode (from t = 4).
    never = np.stack([np.where(t > 3, 2, 1), np.ones(STEPS, int)], axis=1)
    np.testing.assert_array_equal(traces[False]["option"], never)


def test_the_memory_of_end_is_carried_through_the_steps(traces):
    np.testing.assert_array_equal(traces[False]["beta"], np.tile(np.arange(STEPS)[:, None], 2))
    np.testing.assert_array_equal(traces[False]["action"], np.broadcast_to(ACTION, (STEPS, 2, 1)))
    np.testing.assert_array_equal(traces[False]["distinctness"], np.zeros((STEPS, 2)))


def test_a_forced_option_runs_from_the_first_step_through_every_end_and_episode():
    """Forced: option 5 from t = 0 (never the act's fresh choice), never asked for again, even
    where `end` ends it on every step and env 0's episode restarts; beta is still `end`'s.
    One program runs any forced option, and NOT_FORCED gives the normal trace."""
    env = envs.make_env("chain", num_envs=2, episode_length=STEPS)
    run = jax.jit(
        lambda key, forced: evaluation_trace.run_trace(key, env, _act, _end(True), 0, forced=forced)
    )
    forced = jax.tree.map(np.asarray, run(jax.random.key(0), jnp.int32(5)))
    np.testing.assert_array_equal(forced["option"], np.full((STEPS, 2), 5))
    assert not forced["option_end"].any()
    np.testing.assert_array_equal(forced["beta"], np.tile(np.arange(STEPS)[:, None], 2))
    t = np.arange(STEPS)[:, None]
    np.testing.assert_array_equal(forced["alive"], t <= FIRST_EPISODE_DONE)
    normal = jax.tree.map(np.asarray, run(jax.random.key(0), jnp.int32(-1)))
    np.testing.assert_array_equal(normal["option"], np.stack([t[:, 0] + 1] * 2, axis=1))
    np.testing.assert_array_equal(normal["option_end"], t < FIRST_EPISODE_DONE)
