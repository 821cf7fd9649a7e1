"""`target_option_entropy`: the temperature of pi_Omega learned to an entropy target, whatever the
scale of the option values."""

import helpers
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from soc_jax import config as config_lib
from soc_jax import options
from soc_jax.algos.soc import losses, rollout
from soc_jax.config import ConfigError, parse_overrides


def test_temperature_loss_hand_computed():
    entropy = jnp.array([0.2, 0.4])  # mean 0.3, target 0.5: too greedy, T must rise
    loss, m = losses.option_temperature_loss(jnp.asarray(0.5), entropy, jnp.asarray(0.5))
    np.testing.assert_allclose(loss, 0.5 * (0.3 - 0.5), rtol=1e-6)
    g = jax.grad(lambda t: losses.option_temperature_loss(t, entropy, jnp.asarray(0.5))[0])
    np.testing.assert_allclose(g(jnp.asarray(0.5)), -0.2, rtol=1e-6)  # descent raises log T
    np.testing.assert_allclose(m["options/temperature"], np.exp(0.5), rtol=1e-6)


@pytest.mark.parametrize("value_scale", [0.01, 1000.0])
def test_learned_temperature_settles_at_the_entropy_target_at_any_value_scale(value_scale):
    """A fixed table of option values over 64 states, at two scales 10^5 apart: the learned T
    brings the mean entropy of softmax(Q / T) to h log K for both, and T scales with Q."""
    k, h = 4, 0.5
    q = value_scale * jax.random.normal(jax.random.key(0), (64, k))
    target = h * jnp.log(jnp.float32(k))
    tx = optax.adam(0.05)

    def step(carry, _):
        log_t, opt = carry
        pi = jax.nn.softmax(q / jnp.exp(log_t), axis=-1)
        g = jax.grad(lambda t: losses.option_temperature_loss(t, options.entropy(pi), target)[0])
        updates, opt = tx.update(g(log_t), opt)
        return (optax.apply_updates(log_t, updates), opt), jnp.mean(options.entropy(pi))

    log_t = jnp.zeros(())
    (log_t, _), entropy = jax.lax.scan(step, (log_t, tx.init(log_t)), None, 4000)
    np.testing.assert_allclose(float(jnp.mean(entropy[-500:])), float(target), atol=0.02)
    assert 0.1 * value_scale < float(jnp.exp(log_t)) < 10.0 * value_scale


@pytest.fixture(scope="module")
def learned_t():
    return helpers.bandit_setup(helpers.tiny_config(target_option_entropy=0.9))


def test_learned_temperature_lives_in_the_params_and_moves_toward_its_target(learned_t):
    state = learned_t.init(jax.random.key(0))
    cfg = learned_t.cfg
    np.testing.assert_allclose(
        state.params.log_option_temperature, np.log(cfg.algo_section.option_temperature)
    )
    batch = helpers.random_bandit_batch(jax.random.key(1), helpers.TINY["batch_size"], 2)
    new, metrics = learned_t.update(state, batch._replace(terminal=jnp.zeros(4)))
    gap = float(metrics["options/entropy_gap"])
    assert gap != 0.0 and float(metrics["nonfinite/option_temperature"]) == 0.0
    moved = float(new.params.log_option_temperature - state.params.log_option_temperature)
    assert np.sign(moved) == -np.sign(gap)  # below the target (gap < 0) T rises
    np.testing.assert_allclose(
        metrics["options/temperature"], cfg.algo_section.option_temperature, rtol=1e-6
    )


def test_acting_samples_options_at_the_learned_temperature(learned_t):
    """With log T pushed to 10, pi_Omega is uniform whatever Q_Omega is; at -10 it is the argmax
    of the Q_Omega draw that acting makes (the first of its three keys)."""
    state = learned_t.init(jax.random.key(0))
    obs = jnp.ones((4000, 1))
    n = obs.shape[0]
    key = jax.random.key(3)

    def chosen(log_t):
        params = state.params.replace(log_option_temperature=jnp.asarray(log_t))
        args = (params, state.stats, obs, jnp.zeros(n, jnp.int32), jnp.ones(n, bool), key)
        return np.asarray(rollout.policy_act(*args, learned_t.agent, learned_t.cfg)[0]), params

    uniform, _ = chosen(10.0)
    np.testing.assert_allclose(
        np.bincount(uniform, minlength=2) / n, [0.5, 0.5], atol=4 * np.sqrt(0.25 / n)
    )
    greedy, params = chosen(-10.0)
    x = rollout._inputs(state.stats, obs, learned_t.cfg)
    q = rollout._online_option_values(
        learned_t.agent, params, x, jax.random.split(key, 3)[0], learned_t.cfg
    )
    q = np.asarray(q)
    agree = greedy == np.argmax(q, axis=-1)
    # At T = e^-10 only near-ties (|Q_0 - Q_1| of a few T) may go the other way.
    assert agree.mean() > 0.99 and np.all(np.abs(q[:, 0] - q[:, 1])[~agree] < 1e-3)


def test_a_fixed_temperature_adds_nothing_to_the_params():
    state = helpers.bandit_setup(helpers.tiny_config()).init(jax.random.key(0))
    assert state.params.log_option_temperature is None
    one = helpers.bandit_setup(helpers.tiny_config(num_options=1, target_option_entropy=0.5))
    assert one.init(jax.random.key(0)).params.log_option_temperature is None  # nothing to choose


@pytest.mark.parametrize("value", ["1", "1.5", "-0.1"])
def test_entropy_targets_outside_the_unit_interval_are_named(value):
    with pytest.raises(ConfigError, match=f"target_option_entropy={float(value)}"):
        parse_overrides([f"target_option_entropy={value}"])


def test_learned_temperature_trains_through_a_chunk():
    from soc_jax import algorithm
    from soc_jax.algos.soc import algorithm as soc_algorithm

    cfg = config_lib.replace(helpers.tiny_config(), num_seeds=1, target_option_entropy=0.5)
    env = helpers.bandit_setup(helpers.tiny_config()).env
    algo = soc_algorithm.make_soc(cfg, env, env)
    state = algo.init(algorithm.seed_keys(cfg))
    for t0 in (0, 4):
        state, metrics = algo.train_chunk(state, jnp.int32(t0 * cfg.chunk_steps))
    assert np.all(np.isfinite(np.asarray(metrics["options/temperature"])))
    assert float(state.params.log_option_temperature[0]) != 0.0
