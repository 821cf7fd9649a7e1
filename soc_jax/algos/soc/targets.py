"""Option values (paper eqs 10-12 with the soft term explicit) and the soft option Bellman target.

Computed once per update, outside any `jax.grad`, and shared by the critic and termination losses.
Their ranks and shapes are checked on entry (chex, at trace time), as the losses' are: a
misshapen value or bootstrap would broadcast into a wrong target without an error.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import chex
import jax
import jax.numpy as jnp

from soc_jax import options
from soc_jax.networks import tanh_gaussian_log_prob


def per_option_q(
    critic_apply: Callable, critic_params: Any, obs: jax.Array, actions: jax.Array
) -> jax.Array:
    """Q_i(s, a_w)[w] for one action per option: obs [B, O], actions [B, K, A] -> [2, B, K]."""
    chex.assert_rank([obs, actions], [2, 3])
    chex.assert_equal_shape_prefix([obs, actions], 1)
    k = actions.shape[1]
    obs_k = jnp.broadcast_to(obs[:, None, :], obs.shape[:1] + (k,) + obs.shape[1:])
    q_all = critic_apply(critic_params, obs_k, actions)  # [2, B, K (action of w), K (head)]
    return jnp.diagonal(q_all, axis1=-2, axis2=-1)  # entry w: head w at option w's own action


def sampled_option_values(
    policy_apply: Callable,
    critic_apply: Callable,
    policy_params: Any,
    critic_params: Any,
    log_alpha: jax.Array,
    obs: jax.Array,
    key: jax.Array,
) -> jax.Array:
    """One-draw estimate of Q_Omega(s, w) = min_i Q_i(s, a_w)[w] - alpha_w log pi(a_w | s, w),
    a_w ~ pi(. | s, w): the soft value of one reparameterised action per option. [B, K]."""
    mu, log_std = policy_apply(policy_params, obs)  # [B, K, A]
    chex.assert_rank(mu, 3)
    chex.assert_equal_shape([mu, log_std])
    pre_tanh = mu + jnp.exp(log_std) * jax.random.normal(key, mu.shape)
    q = jnp.min(per_option_q(critic_apply, critic_params, obs, jnp.tanh(pre_tanh)), axis=0)
    return q - jnp.exp(log_alpha)[None, :] * tanh_gaussian_log_prob(pre_tanh, mu, log_std)


def option_distribution(
    q_omega: jax.Array, option_temperature: float, bias: jax.Array | None = None
) -> tuple[jax.Array, jax.Array]:
    """pi_Omega = softmax(Q_Omega / T + b) and V_Omega = sum_w pi_Omega Q_Omega (paper eqs
    11-12). [B, K], [B]. b is the usage-balance bias (None: off); V_Omega is then the value of
    the biased policy that acting follows."""
    chex.assert_rank(q_omega, 2)
    pi_omega = jax.nn.softmax(options.option_logits(q_omega, option_temperature, bias), axis=-1)
    return pi_omega, jnp.sum(pi_omega * q_omega, axis=-1)


def option_values(
    policy_apply: Callable,
    critic_apply: Callable,
    policy_params: Any,
    critic_params: Any,
    log_alpha: jax.Array,
    obs: jax.Array,
    key: jax.Array,
    option_temperature: float,
    bias: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Q_Omega(s, w), pi_Omega(w | s) and V_Omega(s) from one sampled action per option (paper
    eqs 10-12). The draw that gives the softmax weights also gives the values, so V_Omega is
    biased upward by about (1 - 1/K) sigma^2 / T for per-option noise sigma; a second,
    independent draw for the values did not pay for its cost (docs/decisions.md).

    Returns:
        q_omega [B, K], pi_omega [B, K], v_omega [B].
    """
    args = (policy_apply, critic_apply, policy_params, critic_params, log_alpha, obs)
    q_omega = sampled_option_values(*args, key)
    pi_omega, v_omega = option_distribution(q_omega, option_temperature, bias)
    return q_omega, pi_omega, v_omega


def agent_option_values(
    agent: Any,
    params: Any,
    critic_params: Any,
    obs: jax.Array,
    key: jax.Array,
    option_temperature: float,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(Q_Omega, pi_Omega, V_Omega) of an `Agent` (`option_values`), on `critic_params` (online
    or target). At K = 1 one draw is exact for V_Omega = Q_Omega."""
    return option_values(
        agent.policy.apply,
        agent.critic.apply,
        params.policy,
        critic_params,
        params.log_alpha,
        obs,
        key,
        option_temperature,
        params.option_bias,
    )


def mean_action_values(agent: Any, params: Any, obs: jax.Array, mu: jax.Array) -> jax.Array:
    """A deterministic Q_Omega for greedy evaluation: min_i Q_i(s, tanh(mu_w))[w], the value of
    the mean action that evaluation executes. `mu` [B, K, A] is the policy's pre-tanh mean at
    obs, which the caller already has. [B, K]."""
    return jnp.min(per_option_q(agent.critic.apply, params.critic, obs, jnp.tanh(mu)), axis=0)


def chosen_by_values(
    q_omega: jax.Array,
    v_omega: jax.Array,
    pi_omega: jax.Array,
    bias: jax.Array,
    temperature: jax.Array | float,
) -> tuple[jax.Array, jax.Array]:
    """(Q_Omega + T b, V_Omega + T sum_w pi_w b_w): the values on which pi_Omega = softmax(Q_Omega
    / T + b) chooses, b being a usage bias on its logits (`termination_advantage=adjusted`).

    pi_Omega [B, K] is the biased policy, so sum_w pi_w (Q'_w - V') = sum_w pi_w Q_w - V_Omega:
    whatever centres the raw advantage under pi_Omega centres this one. Where b cancels a lead
    an option holds at every state, its advantage is that lead less, and it ends as often as
    the options that b favours. [B, K], [B]."""
    chex.assert_rank([q_omega, v_omega, bias], [2, 1, 1])
    chex.assert_equal_shape([q_omega, pi_omega])
    shift = temperature * bias  # [K]
    return q_omega + shift, v_omega + jnp.sum(pi_omega * shift, axis=-1)


def arrival_value(beta: jax.Array, q_omega: jax.Array, v_omega: jax.Array) -> jax.Array:
    """U(s', w) = (1 - beta_w(s')) Q_Omega(s', w) + beta_w(s') V_Omega(s'). [B, K]."""
    chex.assert_rank([q_omega, v_omega], [2, 1])
    chex.assert_equal_shape([beta, q_omega])
    chex.assert_equal_shape_prefix([q_omega, v_omega], 1)
    return (1.0 - beta) * q_omega + beta * v_omega[:, None]


def soft_option_target(
    reward: jax.Array, terminal: jax.Array, gamma: float, u_next: jax.Array
) -> jax.Array:
    """y_w = r + gamma (1 - terminal) U(s', w) for every head w (paper eq 9). [B, K].

    `terminal` is a true termination only: a time-limit truncation still bootstraps.
    """
    chex.assert_rank([reward, u_next], [1, 2])
    chex.assert_equal_shape([reward, terminal])
    chex.assert_equal_shape_prefix([reward, u_next], 1)
    return jax.lax.stop_gradient(reward[:, None] + gamma * (1.0 - terminal[:, None]) * u_next)
