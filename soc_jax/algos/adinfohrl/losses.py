"""AdInfoHRL's objectives as pure functions: the gating, the TD3 target, the advantage weights,
the weighted information estimate with its VAT regulariser, and the critic and actor losses."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp


def gating_log_probs(q1: jax.Array) -> jax.Array:
    """log pi(o | s) = log softmax over o of Q_1(s, mu_o(s)). [..., K] -> [..., K]."""
    return jax.nn.log_softmax(q1, axis=-1)


def state_value(q_twin: jax.Array) -> jax.Array:
    """V(s) = sum_o pi(o | s) min_i Q_i(s, mu_o(s)), the gating read from Q_1 as when acting.
    q_twin [2, B, K] -> [B]."""
    pi = jax.nn.softmax(q_twin[0], axis=-1)
    return jnp.sum(pi * jnp.min(q_twin, axis=0), axis=-1)


def smoothed_target_action(
    key: jax.Array, mu: jax.Array, noise_std: float, noise_clip: float
) -> jax.Array:
    """TD3's target policy smoothing: clip(mu + clip(N(0, std^2), -c, c), -1, 1). [B, A]."""
    noise = jnp.clip(noise_std * jax.random.normal(key, mu.shape), -noise_clip, noise_clip)
    return jnp.clip(mu + noise, -1.0, 1.0)


def td3_target(
    reward: jax.Array, terminal: jax.Array, q_next_twin: jax.Array, gamma: float
) -> jax.Array:
    """y = r + gamma (1 - terminal) min_i Q'_i(s', a'). A time limit is no terminal: it
    bootstraps from the state it cut at. q_next_twin [2, B] -> [B]."""
    return reward + gamma * (1.0 - terminal) * jnp.min(q_next_twin, axis=0)


def gaussian_log_density(noise: jax.Array, std: float) -> jax.Array:
    """log N(noise; 0, std^2 I), summed over the last axis. [..., A] -> [...]."""
    a = noise.shape[-1]
    return -0.5 * jnp.sum((noise / std) ** 2, axis=-1) - a * (
        math.log(std) + 0.5 * math.log(2 * math.pi)
    )


def advantage_weights(advantage: jax.Array, log_behaviour: jax.Array) -> jax.Array:
    """W_i = exp(A_i) / b(a_i | s_i), normalised to sum to 1 over the batch. Formed in log space
    (a softmax), so that the largest weight is exactly exp(0) before the normalisation whatever
    the scale of A. [B] -> [B]."""
    return jax.nn.softmax(advantage - log_behaviour)


def entropy(p: jax.Array) -> jax.Array:
    """H(p) = -sum p log p in nats along the last axis. [..., K] -> [...]."""
    return -jnp.sum(p * jnp.log(jnp.maximum(p, 1e-12)), axis=-1)


def weighted_information(logits: jax.Array, weights: jax.Array) -> dict[str, jax.Array]:
    """The weighted estimates of H(o | s, a) = sum_i W_i H(p(. | x_i)), of H(o) = H(sum_i W_i
    p(. | x_i)) and of I(o; (s, a)) = H(o) - H(o | s, a), for logits [B, K] and weights [B]
    that sum to 1."""
    p = jax.nn.softmax(logits, axis=-1)
    conditional = jnp.sum(weights * entropy(p))
    marginal = entropy(jnp.sum(weights[:, None] * p, axis=0))
    return {
        "conditional_entropy": conditional,
        "marginal_entropy": marginal,
        "information": marginal - conditional,
    }


def vat_inputs(key: jax.Array, x: jax.Array, noise: float) -> jax.Array:
    """x + noise |x| N(0, 1): a perturbation proportional to each input's size."""
    return x + noise * jnp.abs(x) * jax.random.normal(key, x.shape)


def vat_divergence(logits: jax.Array, perturbed_logits: jax.Array) -> jax.Array:
    """Mean KL(p(. | x) || p(. | x~)), the clean p held fixed as VAT's target. [B, K] -> []."""
    p = jax.nn.softmax(jax.lax.stop_gradient(logits), axis=-1)
    log_p = jax.nn.log_softmax(jax.lax.stop_gradient(logits), axis=-1)
    return jnp.mean(jnp.sum(p * (log_p - jax.nn.log_softmax(perturbed_logits, axis=-1)), axis=-1))


def option_loss(
    logits: jax.Array,
    perturbed_logits: jax.Array,
    weights: jax.Array,
    mi_weight: float,
    marginal_entropy_weight: float,
    vat_weight: float,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """lambda (H(o | s, a) - c H(o)) + vat_weight VAT, minimised: it lowers the conditional
    entropy and raises the marginal one, i.e. raises I(o; (s, a)) at c = 1."""
    info = weighted_information(logits, weights)
    vat = vat_divergence(logits, perturbed_logits)
    loss = (
        mi_weight
        * (info["conditional_entropy"] - marginal_entropy_weight * info["marginal_entropy"])
        + vat_weight * vat
    )
    return loss, {**info, "vat": vat, "weight_max": jnp.max(weights)}


def critic_loss(q_twin: jax.Array, target: jax.Array) -> jax.Array:
    """sum_i mean (Q_i(s, a) - y)^2. q_twin [2, B], target [B] -> []."""
    return jnp.sum(jnp.mean((q_twin - jax.lax.stop_gradient(target)) ** 2, axis=-1))


def actor_loss(q1: jax.Array) -> jax.Array:
    """-mean Q_1(s, mu_o(s)) over rows, each at the option the option network assigns its
    (s, a): descending it is the deterministic policy gradient of that option's actor. [B]."""
    return -jnp.mean(q1)
