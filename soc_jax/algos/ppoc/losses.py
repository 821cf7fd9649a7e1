"""PPOC's targets and losses as pure functions of arrays: GAE over a rollout of options, PPO's
clipped surrogate, and the losses of one minibatch."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from soc_jax import options
from soc_jax.algos.on_policy.losses import tanh_gaussian_entropy
from soc_jax.networks import tanh_gaussian_log_prob


def gae(
    reward: jax.Array,
    terminal: jax.Array,
    episode_end: jax.Array,
    value: jax.Array,
    bootstrap: jax.Array,
    gamma: float,
    lam: float,
) -> tuple[jax.Array, jax.Array]:
    """GAE(lambda) advantages and lambda-returns (advantage + value) over a rollout, all [T, N].

    value_t = Q_Omega(s_t, w_t). The value after step t is value_{t+1}, the option actually run
    at s_{t+1}, inside the rollout and the episode, so the advantages telescope into the
    rollout's return at lambda = 1; where either ends it is bootstrap_t = U(s'_t, w_t), the
    expected value over terminating there. A time limit bootstraps; a true termination
    (`terminal`) has no future.
    """
    last = jnp.zeros_like(reward).at[-1].set(1.0)
    cut = jnp.maximum(episode_end, last)
    following = jnp.concatenate([value[1:], value[-1:]], axis=0)
    next_value = jnp.where(cut > 0, bootstrap, following)
    delta = reward + gamma * (1.0 - terminal) * next_value - value

    def back(carried, step):
        d, c = step
        advantage = d + gamma * lam * (1.0 - c) * carried
        return advantage, advantage

    _, advantages = jax.lax.scan(back, jnp.zeros_like(value[0]), (delta, cut), reverse=True)
    return advantages, advantages + value


def clipped_surrogate(
    log_ratio: jax.Array, advantage: jax.Array, clip: float, weight: jax.Array | None = None
) -> tuple[jax.Array, jax.Array]:
    """PPO's loss -E[min(r A, clip(r, 1 - clip, 1 + clip) A)], r = exp(log_ratio), over the rows
    of `weight` (all by default), and the fraction of those rows whose ratio was clipped. [B]."""
    weight = jnp.ones_like(advantage) if weight is None else weight
    ratio = jnp.exp(log_ratio)
    clipped = jnp.clip(ratio, 1.0 - clip, 1.0 + clip)
    objective = jnp.minimum(ratio * advantage, clipped * advantage)
    rows = jnp.maximum(jnp.sum(weight), 1.0)
    fraction = jnp.sum(weight * (jnp.abs(ratio - 1.0) > clip)) / rows
    return -jnp.sum(weight * objective) / rows, fraction


def option_policy_value(q: jax.Array, logits: jax.Array) -> jax.Array:
    """V_Omega(s) = sum_w pi_Omega(w | s) Q_Omega(s, w): the value of a new choice. [..., K]."""
    return jnp.sum(jax.nn.softmax(logits, axis=-1) * q, axis=-1)


def termination_advantage(
    q: jax.Array, logits: jax.Array, option: jax.Array, xi: float
) -> jax.Array:
    """Q_Omega(s, w) - V_Omega(s) + xi: the termination loss beta_w(s) times it, minimised,
    lowers beta where w beats a new choice by pi_Omega by more than -xi and raises it
    elsewhere."""
    return options.active(q, option) - option_policy_value(q, logits) + xi


def normalized(x: jax.Array, weight: jax.Array) -> jax.Array:
    """(x - mean) / std over the rows of `weight`, so one learning rate fits any reward scale."""
    rows = jnp.maximum(jnp.sum(weight), 1.0)
    mean = jnp.sum(weight * x) / rows
    std = jnp.sqrt(jnp.sum(weight * (x - mean) ** 2) / rows)
    return (x - mean) / (std + 1e-8)


class Minibatch(NamedTuple):
    """Rows [B] of a rollout with what the update fixes before its first epoch."""

    x: jax.Array  # [B, O] network inputs at s_t
    pre_tanh: jax.Array  # [B, A]
    option: jax.Array  # [B] int32, w_t
    prev_option: jax.Array  # [B] int32, w_{t-1}, whose termination was sampled at s_t
    episode_start: jax.Array  # [B]
    new_option: jax.Array  # [B] 1.0 where w_t was chosen by pi_Omega at s_t
    old_log_prob: jax.Array  # [B] log pi(a_t | s_t, w_t) before the update
    old_option_log_prob: jax.Array  # [B] log pi_Omega(w_t | s_t) before the update
    advantage: jax.Array  # [B] normalised GAE advantage of a_t
    option_advantage: jax.Array  # [B] normalised lambda-return - V_Omega(s_t) of choosing w_t
    returns: jax.Array  # [B] lambda-return, Q_Omega(s_t, w_t)'s target


def ppoc_losses(
    q: jax.Array,
    beta: jax.Array,
    logits: jax.Array,
    mu: jax.Array,
    log_std: jax.Array,
    batch: Minibatch,
    clip: float,
    xi: float,
) -> dict[str, jax.Array]:
    """The losses of a minibatch, from the networks at its states: q, beta, logits [B, K] and
    mu, log_std [B, K, A]."""
    mu_w = options.active_row(mu, batch.option)
    log_std_w = options.active_row(log_std, batch.option)
    log_prob = tanh_gaussian_log_prob(batch.pre_tanh, mu_w, log_std_w)
    policy_loss, clip_fraction = clipped_surrogate(
        log_prob - batch.old_log_prob, batch.advantage, clip
    )
    log_pi_omega = jax.nn.log_softmax(logits, axis=-1)
    option_loss, option_clip_fraction = clipped_surrogate(
        options.active(log_pi_omega, batch.option) - batch.old_option_log_prob,
        batch.option_advantage,
        clip,
        batch.new_option,
    )
    option_entropy = -jnp.sum(jnp.exp(log_pi_omega) * log_pi_omega, axis=-1)
    beta_advantage = jax.lax.stop_gradient(termination_advantage(q, logits, batch.prev_option, xi))
    continuing = 1.0 - batch.episode_start
    return {
        "value_loss": 0.5 * jnp.mean((options.active(q, batch.option) - batch.returns) ** 2),
        "policy_loss": policy_loss,
        "option_policy_loss": option_loss,
        "termination_loss": jnp.mean(
            options.active(beta, batch.prev_option) * beta_advantage * continuing
        ),
        "entropy": jnp.mean(tanh_gaussian_entropy(batch.pre_tanh, mu_w, log_std_w)),
        "option_entropy": jnp.mean(option_entropy),
        "clip_fraction": clip_fraction,
        "option_clip_fraction": option_clip_fraction,
        "approx_kl": jnp.mean(batch.old_log_prob - log_prob),
        "termination_advantage": jnp.sum(beta_advantage * continuing)
        / jnp.maximum(jnp.sum(continuing), 1.0),
    }
