"""`soc_jax.policy`: a trained policy loads without its replay buffer and acts as the evaluation
does, with options that persist across calls."""

from __future__ import annotations

import dataclasses

import helpers
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tolerances

import envs
from soc_jax import algorithm, checkpoint, policy
from soc_jax.algos.soc import algorithm as soc_algorithm
from soc_jax.types import ActingParts


def _evaluation_trace(pi: policy.Policy, episodes: int, key: jax.Array):
    """The evaluation's own trace of the loaded parameters, `episodes` envs, one seed."""
    env = envs.make_env(
        pi.cfg.env, backend=pi.cfg.backend, episode_length=pi.cfg.episode_length, num_envs=episodes
    )
    one_seed = dataclasses.replace(pi.cfg, num_seeds=1)
    algo = soc_algorithm.make_soc(one_seed, env, env)
    parts = jax.tree.map(lambda x: x[None], ActingParts(params=pi.params, stats=pi.stats))
    return jax.tree.map(lambda x: np.asarray(x[0]), algo.trace(parts, key[None], -1))


def _action_tolerance(pi) -> dict[str, float]:
    """The loaded policy and the evaluation are two programs over one network: a mean action
    sums the fan-ins of its layers (obs, then two hidden layers), squashed into [-1, 1]."""
    hidden = pi.cfg.algo_section.hidden_size
    return tolerances.float32(pi.observation_size + 2 * hidden, 1.0)


def test_loaded_policy_acts_as_the_evaluation(soc_bandit_run):
    pi = policy.load(soc_bandit_run, seed=1)
    assert pi.step == 600 and (pi.observation_size, pi.action_size) == (1, 1)
    trace = _evaluation_trace(pi, 4, jax.random.key(3))
    actions, chosen = helpers.replay_policy(pi, trace, jax.random.key(4))
    np.testing.assert_allclose(actions, trace["action"], **_action_tolerance(pi))
    np.testing.assert_array_equal(chosen, trace["option"])
    # Seed 1 is its own network, not seed 0's.
    other = policy.load(soc_bandit_run, seed=0, step=400)
    assert other.step == 400
    assert not np.allclose(
        other.act(trace["obs"][0], jax.random.key(0), other.initial_state(4))[0], actions[0]
    )


def test_restore_reads_only_parameters_and_statistics(soc_bandit_run, monkeypatch):
    """Structural: the leaves read from disk are exactly those of params and stats."""
    read = []
    original = checkpoint.Checkpointer._read

    def spy(self, step, abstract, partial):
        read.append(set(abstract))
        return original(self, step, abstract, partial)

    monkeypatch.setattr(checkpoint.Checkpointer, "_read", spy)
    pi = policy.load(soc_bandit_run)
    cfg = policy.read_config(soc_bandit_run)
    layout = jax.eval_shape(algorithm.make_from_config(cfg).init, algorithm.seed_keys(cfg))

    def names(field):
        return {(field, *name) for name in checkpoint.leaf_names(getattr(layout, field))}

    assert read == [names("params") | names("stats")]
    assert not read[0] & names("buffer")
    assert not hasattr(pi, "buffer")


def test_options_persist_until_they_terminate(tmp_path):
    """On the chain (20-step episodes), with options that end where beta > 0.5, an untrained
    policy's replayed options equal the evaluation's, and some are carried over from the step
    before. (Sampled terminations draw from other keys than the trace's: tested in
    test_option_quality.py.)"""
    run_dir = tmp_path / "chain"
    helpers.untrained_run(run_dir, ["env=chain", "num_options=3", "eval_termination=threshold"])
    pi = policy.load(run_dir)
    trace = _evaluation_trace(pi, 4, jax.random.key(5))
    actions, chosen = helpers.replay_policy(pi, trace, jax.random.key(6))
    alive = trace["alive"].astype(bool)
    np.testing.assert_array_equal(chosen[alive], trace["option"][alive])
    np.testing.assert_allclose(actions[alive], trace["action"][alive], **_action_tolerance(pi))
    kept = (chosen[1:] == chosen[:-1]) & alive[1:]
    assert kept.any() and (~trace["option_end"][alive]).any()


def test_stochastic_policy_samples_and_new_episodes_rechoose(soc_bandit_run):
    pi = policy.load(soc_bandit_run, deterministic=False)
    obs = jnp.ones((64, 1))
    state = pi.initial_state(64)
    first, state = pi.act(obs, jax.random.key(0), state)
    second, _ = pi.act(obs, jax.random.key(1), state)
    assert first.shape == (64, 1) and np.all(np.abs(np.asarray(first)) <= 1.0)
    assert not np.allclose(first, second)  # Gaussian actions differ between keys
    assert not bool(state.need_option.any())
    assert bool(pi.new_episodes(state, jnp.arange(64) < 3).need_option[:3].all())


def test_bad_seed_and_step_are_named(soc_bandit_run):
    with pytest.raises(
        policy.PolicyError, match=r"seed=2: the run has 2 seed\(s\); expected 0 .. 1"
    ):
        policy.load(soc_bandit_run, seed=2)
    with pytest.raises(
        policy.PolicyError, match="step=500: no checkpoint .* saved steps: 400, 600"
    ):
        policy.load(soc_bandit_run, step=500)
    with pytest.raises(policy.PolicyError, match="not a run directory"):
        policy.load(soc_bandit_run / "checkpoints")
