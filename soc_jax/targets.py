"""Option values (paper eqs 10-12 with the soft term explicit) and the soft option Bellman target.

Computed once per update, outside any `jax.grad`, and shared by the critic and termination losses.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from soc_jax.networks import sample_tanh_gaussian


def per_option_q(
    critic_apply: Callable, critic_params: Any, obs: jax.Array, actions: jax.Array
) -> jax.Array:
    """Q_i(s, a_w)[w] for one action per option: obs [B, O], actions [B, K, A] -> [2, B, K]."""
    k = actions.shape[1]
    obs_k = jnp.broadcast_to(obs[:, None, :], obs.shape[:1] + (k,) + obs.shape[1:])
    q_all = critic_apply(critic_params, obs_k, actions)  # [2, B, K (action of w), K (head)]
    return jnp.diagonal(q_all, axis1=-2, axis2=-1)  # entry w: head w at option w's own action


def option_values(
    policy_apply: Callable,
    critic_apply: Callable,
    policy_params: Any,
    critic_params: Any,
    log_alpha: jax.Array,
    obs: jax.Array,
    key: jax.Array,
    option_temperature: float,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Q_Omega(s, w), pi_Omega(w | s) and V_Omega(s) (paper eqs 10-12, DESIGN.md section 1).

    Q_Omega(s, w) = min_i Q_i(s, a_w)[w] - alpha_w log pi(a_w | s, w), a_w ~ pi(. | s, w);
    pi_Omega = softmax(Q_Omega / option_temperature); V_Omega = sum_w pi_Omega Q_Omega.

    Returns:
        q_omega [B, K], pi_omega [B, K], v_omega [B].
    """
    mu, log_std = policy_apply(policy_params, obs)  # [B, K, A]
    actions, log_prob = sample_tanh_gaussian(key, mu, log_std)  # [B, K, A], [B, K]
    q = jnp.min(per_option_q(critic_apply, critic_params, obs, actions), axis=0)  # [B, K]
    q_omega = q - jnp.exp(log_alpha)[None, :] * log_prob
    pi_omega = jax.nn.softmax(q_omega / option_temperature, axis=-1)
    v_omega = jnp.sum(pi_omega * q_omega, axis=-1)
    return q_omega, pi_omega, v_omega


def arrival_value(beta: jax.Array, q_omega: jax.Array, v_omega: jax.Array) -> jax.Array:
    """U(s', w) = (1 - beta_w(s')) Q_Omega(s', w) + beta_w(s') V_Omega(s'). [B, K]."""
    return (1.0 - beta) * q_omega + beta * v_omega[:, None]


def soft_option_target(
    reward: jax.Array, terminal: jax.Array, gamma: float, u_next: jax.Array
) -> jax.Array:
    """y_w = r + gamma (1 - terminal) U(s', w) for every head w (paper eq 9, DESIGN 4.5). [B, K].

    `terminal` is a true termination only: a time-limit truncation still bootstraps.
    """
    return jax.lax.stop_gradient(reward[:, None] + gamma * (1.0 - terminal[:, None]) * u_next)
