"""Option-critic's targets and losses as pure functions of arrays: n-step option returns, the
termination advantage, and the three losses of one update."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from soc_jax import options
from soc_jax.algos.on_policy.losses import tanh_gaussian_entropy
from soc_jax.networks import tanh_gaussian_log_prob


def n_step_option_returns(
    reward: jax.Array,
    terminal: jax.Array,
    episode_end: jax.Array,
    bootstrap: jax.Array,
    gamma: float,
) -> jax.Array:
    """G_t = r_t + gamma (1 - terminal_t) X_t over a rollout, all arrays [T, N].

    X_t is G_{t+1} while the episode goes on, and bootstrap_t = U(s'_t, w_t) where the rollout
    or the episode ends at t: a time limit bootstraps from the state it cut at; a true
    termination has no future at all.
    """

    def back(following, step):
        r, term, end, boot = step
        carried = jnp.where(end > 0, boot, following)
        g = r + gamma * (1.0 - term) * carried
        return g, g

    last = bootstrap[-1]
    _, returns = jax.lax.scan(back, last, (reward, terminal, episode_end, bootstrap), reverse=True)
    return returns


def epsilon_greedy_value(q: jax.Array, epsilon: float) -> jax.Array:
    """V_Omega(s) under the epsilon-greedy policy over options: (1 - eps) max Q + eps mean Q.
    [..., K] -> [...]."""
    return (1.0 - epsilon) * jnp.max(q, axis=-1) + epsilon * jnp.mean(q, axis=-1)


def termination_advantage(q: jax.Array, option: jax.Array, epsilon: float, xi: float) -> jax.Array:
    """Q_Omega(s, w) - V_Omega(s) + xi: the termination loss beta_w(s) times it, minimised,
    lowers beta where w beats the option policy by more than -xi and raises it elsewhere."""
    return options.active(q, option) - epsilon_greedy_value(q, epsilon) + xi


def option_critic_losses(
    q: jax.Array,
    beta: jax.Array,
    mu: jax.Array,
    log_std: jax.Array,
    pre_tanh: jax.Array,
    option: jax.Array,
    prev_option: jax.Array,
    episode_start: jax.Array,
    returns: jax.Array,
    epsilon: float,
    xi: float,
    entropy_weight: float,
) -> dict[str, jax.Array]:
    """The losses of one rollout, rows [B] (flattened T x N).

    q, beta [B, K] and mu, log_std [B, K, A] are the online networks at s_t; pre_tanh [B, A] the
    action's Gaussian sample; option [B] the option that acted at s_t and prev_option [B] the one
    active before it, whose termination was sampled at s_t (not where s_t starts an episode).
    """
    q_w = options.active(q, option)
    value_loss = 0.5 * jnp.mean((q_w - returns) ** 2)
    mu_w = options.active_row(mu, option)
    log_std_w = options.active_row(log_std, option)
    log_prob = tanh_gaussian_log_prob(pre_tanh, mu_w, log_std_w)
    advantage = jax.lax.stop_gradient(returns - q_w)
    entropy = tanh_gaussian_entropy(pre_tanh, mu_w, log_std_w)
    policy_loss = -jnp.mean(log_prob * advantage) - entropy_weight * jnp.mean(entropy)
    beta_advantage = jax.lax.stop_gradient(termination_advantage(q, prev_option, epsilon, xi))
    continuing = 1.0 - episode_start
    termination_loss = jnp.mean(options.active(beta, prev_option) * beta_advantage * continuing)
    return {
        "value_loss": value_loss,
        "policy_loss": policy_loss,
        "termination_loss": termination_loss,
        "entropy": jnp.mean(entropy),
        "advantage_abs": jnp.mean(jnp.abs(advantage)),
        "termination_advantage": jnp.sum(beta_advantage * continuing)
        / jnp.maximum(jnp.sum(continuing), 1.0),
    }
