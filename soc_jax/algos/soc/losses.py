"""One pure function per SOC objective. Each differentiates its first argument and returns
`(loss, metrics)`; targets and other held-constant quantities arrive as arrays.

Each checks the ranks, shapes and index dtypes of its arrays on entry (chex, at trace time): a
[B] array where [B, 1] belongs would otherwise broadcast into a wrong loss without an error."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import chex
import jax
import jax.numpy as jnp

from soc_jax import options
from soc_jax.algos.soc import clustering
from soc_jax.algos.soc.networks import Assigner
from soc_jax.networks import sample_tanh_gaussian
from soc_jax.types import Metrics

_DIST_EPS = 1e-12  # keeps the gradient of |z_i - z_j| finite at z_i = z_j


def _per_option_mean(values: jax.Array, option: jax.Array, num_options: int) -> jax.Array:
    """sum_w mean over the tuples assigned to w of values; an option with no tuple adds 0. []."""
    mask = jax.nn.one_hot(option, num_options)  # [B, K]
    counts = jnp.sum(mask, axis=0)  # [K]
    per_option = jnp.sum(mask * values[:, None], axis=0) / jnp.maximum(counts, 1.0)
    return jnp.sum(per_option)


def critic_loss(
    critic_params: Any,
    critic_apply: Callable,
    obs: jax.Array,
    action: jax.Array,
    target: jax.Array,
    head_mask: jax.Array,
) -> tuple[jax.Array, Metrics]:
    """Soft option evaluation (paper 4.5): sum_i 0.5 * sum_w mask (Q_i(s, a)[w] - y_w)^2 / B.

    Args:
        obs [B, O]; action [B, A]; target [B, K] the soft option targets y_w (held constant);
        head_mask [B, K]: one-hot of the assigned option (`critic_heads=assigned`, the paper), or
            all ones (`critic_heads=all`, intra-option learning of every head).
    """
    chex.assert_rank([obs, action, target], 2)
    chex.assert_equal_shape([target, head_mask])
    chex.assert_equal_shape_prefix([obs, action, target], 1)
    target = jax.lax.stop_gradient(target)
    q = critic_apply(critic_params, obs, action)  # [2, B, K]
    sq_err = head_mask[None] * (q - target[None]) ** 2
    loss = 0.5 * jnp.sum(sq_err) / obs.shape[0]
    q_assigned = jnp.sum(head_mask[None] * q, axis=-1) / jnp.maximum(jnp.sum(head_mask, -1), 1.0)
    return loss, {
        "critic/loss": loss,
        "critic/q": jnp.mean(q_assigned),
        "critic/target": jnp.sum(head_mask * target) / jnp.sum(head_mask),
    }


def policy_loss(
    policy_params: Any,
    policy_apply: Callable,
    critic_apply: Callable,
    critic_params: Any,
    obs: jax.Array,
    option: jax.Array,
    alpha: jax.Array,
    key: jax.Array,
) -> tuple[jax.Array, Metrics]:
    """Reparameterised intra-option policy loss (paper 4.6, eqs 14-16).

    L_pi = sum_w mean over tuples with w_t = w of (alpha_w log pi(a~ | s, w) - min_i Q_i(s, a~)[w]),
    a~ = tanh(mu_w + std_w eps). An option with no tuple in the batch gets an exactly zero gradient.

    Args:
        obs [B, O]; option [B] int32 the option each tuple trains; alpha [K] (held constant).

    Returns:
        loss and metrics; metrics["policy/log_prob"] [B] feeds the temperature loss.
    """
    chex.assert_rank([obs, option, alpha], [2, 1, 1])
    chex.assert_type(option, int)
    chex.assert_equal_shape_prefix([obs, option], 1)
    k = alpha.shape[0]
    mu, log_std = policy_apply(policy_params, obs)  # [B, K, A]
    mu_w = options.active_row(mu, option)  # [B, A]
    log_std_w = options.active_row(log_std, option)
    action, log_prob = sample_tanh_gaussian(key, mu_w, log_std_w)  # [B, A], [B]
    q = critic_apply(critic_params, obs, action)  # [2, B, K]
    q_w = options.active(jnp.min(q, axis=0), option)  # [B]
    alpha_w = jax.lax.stop_gradient(alpha)[option]
    loss = _per_option_mean(alpha_w * log_prob - q_w, option, k)
    return loss, {
        "policy/loss": loss,
        "policy/entropy": -jnp.mean(log_prob),
        "policy/log_prob": jax.lax.stop_gradient(log_prob),
    }


def alpha_loss(
    log_alpha: jax.Array, log_prob: jax.Array, option: jax.Array, target_entropy: float
) -> tuple[jax.Array, Metrics]:
    """Temperature loss, one alpha per option (SAC v2 eq 18 per option):

    L_alpha = sum_w mean over tuples with w_t = w of -log_alpha_w (log pi(a~ | s, w) + H_target).

    Args:
        log_alpha [K]; log_prob [B] of the sampled action of each tuple's option (held constant).
    """
    chex.assert_rank([log_alpha, log_prob], 1)
    chex.assert_equal_shape([log_prob, option])
    chex.assert_type(option, int)
    log_prob = jax.lax.stop_gradient(log_prob)
    loss = _per_option_mean(
        -log_alpha[option] * (log_prob + target_entropy), option, log_alpha.shape[0]
    )
    return loss, {"alpha/loss": loss, "alpha/mean": jnp.mean(jnp.exp(log_alpha))}


def _masked_mean(values: jax.Array, mask: jax.Array) -> jax.Array:
    return jnp.sum(mask * values) / jnp.maximum(jnp.sum(mask), 1.0)


def termination_loss(
    termination_params: Any,
    termination_apply: Callable,
    next_obs: jax.Array,
    option: jax.Array | None,
    terminal: jax.Array,
    q_next: jax.Array,
    v_next: jax.Array,
    termination_reg: float | jax.Array,
    relative: bool = False,
    option_weights: jax.Array | None = None,
    advantage_scale: float | jax.Array = 1.0,
    entropy: float = 0.0,
) -> tuple[jax.Array, Metrics]:
    """Option-critic termination loss (paper 4.7, eq 20, with the regulariser xi):

    L_beta = mean((1 - terminal) beta_w(s') const(A_w(s') + xi)),
    A_w(s') = (Q_Omega(s', w) - V_Omega(s')) / advantage_scale.

    Gradient descent lowers beta where the option is still better than V_Omega(s') - xi and raises
    it where it is worse. Args: next_obs [B, O]; q_next [B, K]; v_next [B].
    `option` [B]: the option whose beta each tuple trains. `option=None` with `option_weights`
    [B, K]: every option's beta, each weighted. With 1/K (`termination_option=uniform`) an
    option's beta is trained as much where pi_Omega would not pick it as where it would.
    `relative`: xi = termination_reg * mean_B |V_Omega(s')|, a deliberation cost in units of the
    return scale. Adam makes beta follow the sign of the mean advantage, not its size, so an
    absolute xi that is tiny next to the gaps between option values has no effect.
    `advantage_scale`: a running std of the advantage, so that a learned xi is scale-free.
    `termination_reg` may be [K], one cost per option (`option_duration_scope=each`).
    `entropy` tau: the loss gains -tau H(beta_w(s')) per term, whose gradient on beta is tau
    logit(beta); it is folded into the constant, A + xi + tau logit(beta). The loss is linear
    in beta without it, so beta goes to 0 or 1 by the sign of A + xi; with it, each beta
    settles at sigmoid(-(A + xi) / tau).

    Returns:
        loss and metrics (means over non-terminal tuples); metrics["termination/beta_all"] [B, K]
        is beta(s') of every option and metrics["termination/advantage_sq"] the mean squared
        unscaled advantage (both held constant).
    """
    chex.assert_rank([terminal, q_next, v_next], [1, 2, 1])
    chex.assert_equal_shape([terminal, v_next])
    chex.assert_equal_shape_prefix([q_next, v_next], 1)
    if option is None:
        chex.assert_equal_shape([option_weights, q_next])
    else:
        chex.assert_equal_shape([option, terminal])
        chex.assert_type(option, int)
    beta = termination_apply(termination_params, next_obs)  # [B, K]
    xi = termination_reg * jnp.mean(jnp.abs(v_next)) if relative else termination_reg
    raw = q_next - v_next[:, None]  # [B, K]
    advantage = jax.lax.stop_gradient(raw / advantage_scale + xi)  # [B, K], a constant
    signal = advantage  # d loss / d beta per term
    if entropy:
        clipped = jax.lax.stop_gradient(jnp.clip(beta, 1e-6, 1.0 - 1e-6))
        signal = advantage + entropy * (jnp.log(clipped) - jnp.log1p(-clipped))
    if option is None:
        weights = jax.lax.stop_gradient(option_weights)
    else:
        weights = jax.nn.one_hot(option, q_next.shape[-1])
    alive = 1.0 - terminal
    loss = jnp.mean(alive * jnp.sum(weights * beta * signal, axis=-1))
    return loss, {
        "termination/loss": loss,
        "termination/xi": jax.lax.stop_gradient(jnp.asarray(xi, jnp.float32)),
        "termination/beta": jax.lax.stop_gradient(
            _masked_mean(jnp.sum(weights * beta, axis=-1), alive)
        ),
        "termination/advantage": _masked_mean(jnp.sum(weights * advantage, axis=-1), alive),
        "termination/advantage_sq": jax.lax.stop_gradient(
            _masked_mean(jnp.sum(weights * raw**2, axis=-1), alive)
        ),
        "termination/beta_all": jax.lax.stop_gradient(beta),
    }


class AssignerWeights(NamedTuple):
    """Term weights of the assigner loss (plain floats, bound statically)."""

    kl: float = 1.0
    rec: float = 1.0
    vat: float = 1.0
    act: float = 0.1
    sparsity: float = 0.0
    variance: float = 0.0


def kl_rows(p: jax.Array, q: jax.Array) -> jax.Array:
    """KL(p_i || q_i) per row, [N, K] -> [N]; 0 log 0 = 0."""
    safe_p = jnp.where(p > 0, p, 1.0)
    return jnp.sum(jnp.where(p > 0, p * (jnp.log(safe_p) - jnp.log(q)), 0.0), axis=-1)


def vat_loss(
    assigner_params: Any,
    assigner: Assigner,
    x: jax.Array,
    q: jax.Array,
    noise: jax.Array,
    nu: float,
) -> jax.Array:
    """KL(q(x) || q(x + r)) averaged over the batch, q(x) held constant.

    Miyato et al.'s direction and target: the clean prediction is the fixed reference and the
    perturbed one is pulled towards it. The paper writes l_vat = KL(q(x + r) || q(x)) (beside
    its eq 4); with the clean side held fixed that reverse KL is mode-seeking, and it lets the
    perturbed prediction drop clusters the clean one gives mass to, which is the smoothness VAT
    is meant to enforce."""
    chex.assert_rank([x, q], 2)
    chex.assert_equal_shape([x, noise])
    z_noisy, centres = assigner.apply(assigner_params, x + noise, method=Assigner.encode)
    q_noisy = clustering.soft_assignment(z_noisy, centres, nu)
    return jnp.mean(kl_rows(jax.lax.stop_gradient(q), q_noisy))


def assigner_loss(
    assigner_params: Any,
    assigner: Assigner,
    x: jax.Array,
    p: jax.Array,
    noise: jax.Array,
    pair: jax.Array,
    d_act: jax.Array,
    weights: AssignerWeights,
    nu: float,
) -> tuple[jax.Array, Metrics]:
    """DEC assigner loss (paper 4.1, eqs 1-7):

    kl KL(P||Q) + rec |x - xhat|^2 + vat KL(q(x)||q(x + r)) + act (|z_i - z_j| - D_act(i, j))^2
    + sparsity sum_w (mean_i q_iw - 1/K)^2 - variance sum_w var_i q_iw.

    Args:
        x [B, D] normalised [s, a]; p [B, K] DEC target (held constant); noise [B, D] the VAT
        perturbation r; pair [B] int32, the partner j of each i; d_act [B] symmetric policy KL of
        each pair (held constant).
    """
    chex.assert_rank([x, p, pair, d_act], [2, 2, 1, 1])
    chex.assert_equal_shape([x, noise])
    chex.assert_equal_shape([pair, d_act])
    chex.assert_type(pair, int)
    p, d_act = jax.lax.stop_gradient(p), jax.lax.stop_gradient(d_act)
    z, x_hat, centres = assigner.apply(assigner_params, x)
    q = clustering.soft_assignment(z, centres, nu)  # [B, K]
    kl = jnp.mean(kl_rows(p, q))
    rec = jnp.mean(jnp.sum((x - x_hat) ** 2, axis=-1))
    vat = vat_loss(assigner_params, assigner, x, q, noise, nu)
    dist = jnp.sqrt(jnp.sum((z - z[pair]) ** 2, axis=-1) + _DIST_EPS)
    act = jnp.mean((dist - d_act) ** 2)
    usage = jnp.mean(q, axis=0)  # [K]
    sparsity = jnp.sum((usage - 1.0 / q.shape[1]) ** 2)
    variance = -jnp.sum(jnp.var(q, axis=0))
    loss = (
        weights.kl * kl
        + weights.rec * rec
        + weights.vat * vat
        + weights.act * act
        + weights.sparsity * sparsity
        + weights.variance * variance
    )
    hard = jax.nn.one_hot(jnp.argmax(q, axis=-1), q.shape[1])
    return loss, {
        "assigner/loss": loss,
        "assigner/kl": kl,
        "assigner/reconstruction": rec,
        "assigner/vat": vat,
        "assigner/actionable": act,
        "assigner/sparsity": sparsity,
        "assigner/variance": variance,
        "assigner/balance": jnp.min(jnp.mean(hard, 0)) * q.shape[1],
    }


def reconstruction_loss(
    assigner_params: Any, assigner: Assigner, x: jax.Array
) -> tuple[jax.Array, Metrics]:
    """Autoencoder pre-training loss |x - xhat|^2 (DEC's initialisation stage)."""
    _, x_hat, _ = assigner.apply(assigner_params, x)
    rec = jnp.mean(jnp.sum((x - x_hat) ** 2, axis=-1))
    return rec, {"assigner/reconstruction": rec}
