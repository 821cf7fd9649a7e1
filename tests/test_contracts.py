"""The shape contracts at the entry of SOC's losses and targets: a misshapen array is refused
where it would otherwise broadcast into a wrong, silently shaped result."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from soc_jax.algos.soc import losses, targets

B, K, O, A = 5, 3, 4, 2


def _critic(params, obs, action):
    del params
    return jnp.zeros((2,) + obs.shape[:-1] + (K,)) + jnp.sum(action, -1, keepdims=True)


def test_the_soft_target_takes_rewards_per_tuple_only():
    reward, terminal, u_next = jnp.ones(B), jnp.zeros(B), jnp.ones((B, K))
    assert targets.soft_option_target(reward, terminal, 0.5, u_next).shape == (B, K)
    with pytest.raises(AssertionError, match="rank"):
        # [B, 1] would broadcast to a [B, 1, K] target.
        targets.soft_option_target(reward[:, None], terminal, 0.5, u_next)
    with pytest.raises(AssertionError, match="shape"):
        targets.soft_option_target(reward, terminal[:1], 0.5, u_next)


def test_the_arrival_value_needs_one_beta_per_option_value():
    beta, q_omega, v_omega = jnp.full((B, K), 0.5), jnp.ones((B, K)), jnp.zeros(B)
    np.testing.assert_array_equal(targets.arrival_value(beta, q_omega, v_omega), 0.5)
    with pytest.raises(AssertionError, match="shape"):
        targets.arrival_value(beta[:, :1], q_omega, v_omega)
    with pytest.raises(AssertionError, match="rank"):
        targets.arrival_value(beta, q_omega, v_omega[:, None])


def test_the_critic_loss_needs_a_mask_of_the_target_s_shape_and_one_batch():
    obs, action, y = jnp.zeros((B, O)), jnp.zeros((B, A)), jnp.ones((B, K))
    loss, _ = losses.critic_loss(None, _critic, obs, action, y, jnp.ones((B, K)))
    np.testing.assert_allclose(loss, 2 * 0.5 * K)  # two critics, squared error 1 per head
    with pytest.raises(AssertionError, match="shape"):
        losses.critic_loss(None, _critic, obs, action, y, jnp.ones((B, 1)))
    with pytest.raises(AssertionError):
        losses.critic_loss(None, _critic, obs[:-1], action, y, jnp.ones((B, K)))


def test_option_indices_must_be_integers():
    log_prob, option = jnp.zeros(B), jnp.zeros(B, jnp.int32)
    loss, _ = losses.alpha_loss(jnp.zeros(K), log_prob, option, -1.0)
    np.testing.assert_allclose(loss, 0.0)
    with pytest.raises(AssertionError, match="type"):
        losses.alpha_loss(jnp.zeros(K), log_prob, option.astype(jnp.float32), -1.0)
