"""`update_step`: one gradient step on every SOC objective, and the assigner's own steps.

Every gradient is taken at the pre-update parameters and the optimizer is applied once (Acme).
Non-finite losses or gradients never reach the parameters: the update is skipped and counted.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from soc_jax import buffer as buffer_lib
from soc_jax import normalization, options
from soc_jax.algos import nonfinite
from soc_jax.algos.soc import clustering, losses, option_assignment, targets
from soc_jax.algos.soc.networks import Agent, Assigner
from soc_jax.algos.soc.types import DeliberationState, Params, SOCState
from soc_jax.config import Config
from soc_jax.networks import gaussian_sym_kl
from soc_jax.types import Metrics, Transition

ADVANTAGE_EMA = 0.01  # rate of the running advantage scale: about the last 100 updates
ACTING_EMA = 0.01  # rate of the acting options' mean beta: about the last 100 env steps


def _apply_gradients(finite: jax.Array, grads: Params, state: SOCState, agent: Agent, cfg: Config):
    """(params, opt, target critic) after an optimizer step and the Polyak update; the state's
    own if not finite."""
    params, opt = nonfinite.apply_where(finite, agent.tx, grads, state.opt, state.params)
    target = optax.incremental_update(
        params.critic, state.target_critic, cfg.algo_section.tau
    )  # (new, old)
    return params, opt, nonfinite.select(finite, target, state.target_critic)


def net_inputs(state: SOCState, obs: jax.Array, cfg: Config) -> jax.Array:
    """What the policy, critics and termination head see: normalised obs when configured."""
    return normalization.normalize(state.stats, obs) if cfg.normalize_observations else obs


def assigner_inputs(state: SOCState, obs: jax.Array, action: jax.Array, cfg: Config) -> jax.Array:
    """x = normalise([s, a]) (or normalise(s), `assigner_input=state`) with the running stats."""
    return option_assignment.assigner_features(
        state.stats, obs, action, cfg.algo_section.assigner_input
    )


def training_options(state: SOCState, batch: Transition, agent: Agent, cfg: Config) -> jax.Array:
    """w_t for each tuple: `dec` uses the assigner's cluster once it is ready, `executed` never."""
    if not agent.variants.trains_by_cluster:
        return batch.option
    x = assigner_inputs(state, batch.obs, batch.action, cfg)
    dec = option_assignment.dec_options(
        state.assigner.params,
        agent.assigner,
        x,
        cfg.algo_section.dec_nu,
        cfg.algo_section.dec_balance_iterations,
    )
    return option_assignment.training_options(batch.option, dec, state.assigner.ready)


def _advantage_scale(d: DeliberationState) -> jax.Array:
    """Running RMS of the termination advantage; 1 until the first update has been seen."""
    return jnp.where(
        d.adv_weight > 0, jnp.sqrt(d.adv_sq / jnp.maximum(d.adv_weight, 1e-12)) + 1e-6, 1.0
    )


def observe_acting_beta(
    d: DeliberationState,
    beta_w: jax.Array,
    live: jax.Array,
    option: jax.Array | None = None,
) -> DeliberationState:
    """Fold one env step into the running mean of the acting option's beta(s'): beta_w [N] of
    each env's active option at s', live [N] where the episode goes on past s' (only there can
    the option end by its beta).

    With one mean per option (`option_duration_scope=each`, acting_beta [K]), `option` [N] says
    which option each env runs, and every option's EMA moves at every step with a live env:
    acting_weight_w follows w's share of the live envs, acting_beta_w the share-weighted beta,
    so their ratio is w's mean beta over the steps it ran and acting_weight_w how much it runs
    now (an option that stops running fades to weight 0 instead of keeping a stale mean)."""
    live = live.astype(beta_w.dtype)
    n = jnp.sum(live)
    rate = jnp.where(n > 0, ACTING_EMA, 0.0)
    # One shared mean is the case of a single option that every env runs (share 1).
    per_option = d.acting_beta.ndim == 1
    k = d.acting_beta.shape[0] if per_option else 1
    which = option if per_option else jnp.zeros(beta_w.shape, jnp.int32)
    members = live[:, None] * jax.nn.one_hot(which, k)  # [N, K]
    share = jnp.sum(members, axis=0) / jnp.maximum(n, 1.0)
    weighted = jnp.sum(members * beta_w[:, None], axis=0) / jnp.maximum(n, 1.0)
    if not per_option:
        share, weighted = share[0], weighted[0]
    return d.replace(
        acting_beta=(1.0 - rate) * d.acting_beta + rate * weighted,
        acting_weight=(1.0 - rate) * d.acting_weight + rate * share,
    )


def acting_mean_beta(d: DeliberationState) -> jax.Array:
    """The running mean of the acting option's beta(s'), debiased by the EMA's weight."""
    return d.acting_beta / jnp.maximum(d.acting_weight, 1e-12)


def deliberation_step(
    d: DeliberationState, advantage_sq: jax.Array, cfg: Config
) -> DeliberationState:
    """Dual ascent on xi for the duration target: xi <- max(0, xi + lr (mean beta - 1/D)).

    The mean is the acting option's beta(s') along the envs' own recent steps
    (`observe_acting_beta`): the probability that the running option ends at s', which makes the
    mean duration D when it equals 1/D. It is measured on-policy, not on the replay batch: the
    batch's states and executed options are those of older policies, and on hopper its mean
    beta stayed near 1/D while the options being run lasted 50-90 steps. The advantage scale's
    EMA takes the batch's mean squared advantage.
    """
    seen = d.acting_weight > 0
    step = jnp.where(seen, acting_mean_beta(d) - 1.0 / cfg.algo_section.target_option_duration, 0.0)
    per_option = d.xi.ndim == 1  # option_duration_scope=each
    if per_option:
        # The dual of sum_w share_w (beta_w - 1/D) = 0, times K: at equal shares each xi_w moves
        # as the shared xi would, and an option that has stopped running stops moving. Without
        # the share, an unused option's stale mean drove its xi without bound (to 77 advantage
        # stds on hopper), and it ran for hundreds of steps once chosen again.
        step = step * (d.acting_weight * d.acting_weight.shape[0])
    xi = d.xi + cfg.algo_section.deliberation_lr * step
    # One cost for all options is a cost of ending (>= 0, the paper's xi). Per option it may
    # turn into a bonus: an option that leads V_Omega wherever it runs never ends at xi = 0,
    # and only a negative xi ends it after D steps on average.
    if not per_option:
        xi = jnp.maximum(0.0, xi)
    return d.replace(
        xi=xi,
        adv_sq=(1.0 - ADVANTAGE_EMA) * d.adv_sq + ADVANTAGE_EMA * advantage_sq,
        adv_weight=(1.0 - ADVANTAGE_EMA) * d.adv_weight + ADVANTAGE_EMA,
    )


class TerminationStep(NamedTuple):
    """The termination head's part of an update. K = 1 trains no head: loss and beta are None."""

    loss: jax.Array | None
    grads: Any
    metrics: Metrics
    u_next: jax.Array  # U(s', w) [B, K], what the critic's target bootstraps from
    beta_next: jax.Array | None  # beta_w(s') [B, K]
    deliberation: DeliberationState | None  # after xi's dual step, with the duration target


def termination_step(
    state: SOCState,
    next_obs: jax.Array,
    option: jax.Array,
    terminal: jax.Array,
    q_next: jax.Array,
    pi_next: jax.Array,
    v_next: jax.Array,
    agent: Agent,
    cfg: Config,
) -> TerminationStep:
    """The termination loss's gradient at s' and the arrival value U(s', w) from the same
    forward pass, given the option values at s' (`targets.agent_option_values`)."""
    temperature = cfg.algo_section.option_temperature
    if not agent.has_options:
        # One option: V_Omega = Q_Omega, so U = Q_Omega whatever beta is (SAC's target), and
        # the termination head, which nothing reads, is not trained (its optimizer is
        # optax.set_to_zero, see make_agent).
        zeros = jax.tree.map(jnp.zeros_like, state.params.termination)
        return TerminationStep(None, zeros, {}, q_next, None, state.deliberation)
    deliberation = state.deliberation
    if deliberation is None:
        xi, relative, scale = (
            cfg.algo_section.termination_reg,
            agent.variants.relative_termination_reg,
            1.0,
        )
    else:
        xi, relative, scale = deliberation.xi, False, _advantage_scale(deliberation)
    trained_option, trained_weights = agent.variants.termination_targets(option, pi_next)
    q_term, v_term = agent.variants.termination_values(
        q_next, v_next, pi_next, state.params.option_bias, temperature
    )
    (l_b, m_b), g_b = jax.value_and_grad(losses.termination_loss, has_aux=True)(
        state.params.termination,
        agent.termination.apply,
        next_obs,
        trained_option,
        terminal,
        q_term,
        v_term,
        xi,
        relative,
        trained_weights,
        scale,
        cfg.algo_section.termination_entropy,
    )
    beta_next = m_b.pop("termination/beta_all")  # [B, K], the same forward pass
    advantage_sq = m_b.pop("termination/advantage_sq")
    u_next = targets.arrival_value(beta_next, q_next, v_next)
    if deliberation is not None:
        deliberation = deliberation_step(deliberation, advantage_sq, cfg)
        m_b["termination/advantage_scale"] = scale
        acting = acting_mean_beta(deliberation)
        m_b["termination/acting_beta"] = jnp.mean(acting)
        if agent.variants.per_option_duration:  # one xi and acting beta per option
            m_b["termination/xi"] = jnp.mean(xi)  # the costs this update used
            m_b["termination/xi_min"] = jnp.min(xi)
            m_b["termination/xi_max"] = jnp.max(xi)
            m_b["termination/acting_beta_max"] = jnp.max(acting)
            m_b["termination/acting_beta_min"] = jnp.min(acting)
    return TerminationStep(l_b, g_b, m_b, u_next, beta_next, deliberation)


def update_step(
    state: SOCState, batch: Transition, agent: Agent, cfg: Config
) -> tuple[SOCState, Metrics]:
    """One step on critic, policy, temperatures and termination, then the Polyak update."""
    key, k_next, k_pi = jax.random.split(state.key, 3)
    p = state.params
    obs, next_obs = net_inputs(state, batch.obs, cfg), net_inputs(state, batch.next_obs, cfg)
    option = training_options(state, batch, agent, cfg)  # [B]
    k = agent.num_options

    # Targets: computed once, shared by the critic and termination losses.
    q_next, pi_next, v_next = targets.agent_option_values(
        agent, p, state.target_critic, next_obs, k_next, cfg.algo_section.option_temperature
    )
    term = termination_step(
        state, next_obs, option, batch.terminal, q_next, pi_next, v_next, agent, cfg
    )
    grad = jax.value_and_grad
    y = targets.soft_option_target(batch.reward, batch.terminal, cfg.gamma, term.u_next)  # [B, K]
    head_mask = agent.variants.head_mask(option, y)
    alpha = jnp.exp(p.log_alpha)

    (l_q, m_q), g_q = grad(losses.critic_loss, has_aux=True)(
        p.critic, agent.critic.apply, obs, batch.action, y, head_mask
    )
    (l_pi, m_pi), g_pi = grad(losses.policy_loss, has_aux=True)(
        p.policy, agent.policy.apply, agent.critic.apply, p.critic, obs, option, alpha, k_pi
    )
    log_prob = m_pi.pop("policy/log_prob")
    (l_a, m_a), g_a = grad(losses.alpha_loss, has_aux=True)(
        p.log_alpha, log_prob, option, -cfg.algo_section.target_entropy_scale * agent.action_size
    )
    trained = {"critic": (l_q, g_q), "policy": (l_pi, g_pi), "alpha": (l_a, g_a)}

    grads = Params(
        policy=g_pi,
        critic=g_q,
        termination=term.grads,
        log_alpha=g_a,
        option_bias=None if p.option_bias is None else jnp.zeros_like(p.option_bias),
    )
    if agent.has_options:
        trained["termination"] = (term.loss, term.grads)
    finite_by_loss = {
        name: jnp.isfinite(loss) & nonfinite.all_finite(g) for name, (loss, g) in trained.items()
    }
    finite = jnp.all(jnp.stack(list(finite_by_loss.values())))
    params, opt, target = _apply_gradients(finite, grads, state, agent, cfg)
    deliberation = term.deliberation
    if deliberation is not None:
        deliberation = nonfinite.select(finite, deliberation, state.deliberation)

    counters = nonfinite.count_skips(state.counters, finite)
    new_state = state.replace(
        params=params,
        target_critic=target,
        deliberation=deliberation,
        opt=opt,
        key=key,
        counters=counters,
    )
    usage = jnp.mean(jax.nn.one_hot(option, k), axis=0)
    metrics = {
        **m_q,
        **m_pi,
        **m_a,
        **term.metrics,
        "options/value_next": jnp.mean(v_next),
        "options/pi_entropy": jnp.mean(options.entropy(pi_next)),
        "options/train_usage_min": jnp.min(usage) * k,
        # How far the usage bias moves pi_Omega's logits: the largest gap between two options.
        **({"options/bias_spread": jnp.ptp(p.option_bias)} if p.option_bias is not None else {}),
        **({"termination/beta_next_mean": jnp.mean(term.beta_next)} if agent.has_options else {}),
        **{f"alpha/option_{w}": alpha[w] for w in range(k)},
        **{f"nonfinite/{name}": (~ok).astype(jnp.float32) for name, ok in finite_by_loss.items()},
    }
    return new_state, metrics


# --- The DEC assigner: pre-training, k-means seeding, and its minibatch steps on the window. ---


def _skips_after(skips: jax.Array, ok: jax.Array) -> jax.Array:
    """The assigner's run of skipped minibatch steps after one more step (`ok`: not skipped)."""
    return jnp.where(ok, 0, skips + 1)


def _window_inputs(state: SOCState, cfg: Config) -> tuple[jax.Array, Transition]:
    data = buffer_lib.newest(state.buffer, cfg.algo_section.assigner_window)
    return assigner_inputs(state, data.obs, data.action, cfg), data


def _policy_distribution(
    state: SOCState, obs: jax.Array, option: jax.Array, agent: Agent, cfg: Config
) -> tuple[jax.Array, jax.Array]:
    """Pre-tanh Gaussian (mu, log_std) [B, A] of option[b] at obs[b]."""
    mu, log_std = agent.policy.apply(state.params.policy, net_inputs(state, obs, cfg))
    return options.active_row(mu, option), options.active_row(log_std, option)


def _set_centres(assigner_params, centres: jax.Array):
    inner = dict(assigner_params["params"])
    inner["centres"] = centres
    return {**assigner_params, "params": inner}


def _refit_centres(assigner_params, agent: Agent, x: jax.Array, key: jax.Array | None, cfg: Config):
    """k-means in latent space: k-means++ seeding when `key` is given, else the current centres."""
    z, centres = agent.assigner.apply(assigner_params, x, method=Assigner.encode)
    if key is not None:
        centres = clustering.kmeans(key, z, agent.num_options, cfg.algo_section.kmeans_iters)
    else:
        centres = clustering.lloyd(z, centres, cfg.algo_section.kmeans_iters)
    return _set_centres(assigner_params, centres)


def assigner_init(
    state: SOCState, key: jax.Array, agent: Agent, cfg: Config
) -> tuple[SOCState, Metrics]:
    """Pre-train the autoencoder on the window (reconstruction only), then seed u with k-means."""
    x, _ = _window_inputs(state, cfg)
    k_batches, k_means = jax.random.split(key)

    def pretrain(carry, k_batch):
        params, opt, skips = carry
        idx = jax.random.randint(k_batch, (cfg.algo_section.assigner_batch,), 0, x.shape[0])
        (loss, _), g = jax.value_and_grad(losses.reconstruction_loss, has_aux=True)(
            params, agent.assigner, x[idx]
        )
        params, opt, ok = nonfinite.apply_keeping_finite(agent.assigner_tx, g, opt, params)
        return (params, opt, _skips_after(skips, ok)), loss

    a = state.assigner
    (params, opt, skips), rec = jax.lax.scan(
        pretrain,
        (a.params, a.opt, a.consecutive_skips),
        jax.random.split(k_batches, cfg.algo_section.assigner_pretrain_steps),
    )
    params = _refit_centres(params, agent, x, k_means, cfg)
    assigner = a.replace(
        params=params, opt=opt, ready=jnp.ones((), jnp.bool_), consecutive_skips=skips
    )
    rec_last = rec[-1] if cfg.algo_section.assigner_pretrain_steps else jnp.zeros(())
    return state.replace(assigner=assigner), {"assigner/pretrain_reconstruction": rec_last}


def vat_noise(
    key: jax.Array, assigner_params, agent: Agent, x: jax.Array, cfg: Config
) -> jax.Array:
    """The VAT perturbation r: Gaussian with std vat_eps, or Miyato's one power-iteration step."""
    noise = cfg.algo_section.vat_eps * jax.random.normal(key, x.shape)
    if not agent.variants.adversarial_vat:
        return noise
    z, centres = agent.assigner.apply(assigner_params, x, method=Assigner.encode)
    q = clustering.soft_assignment(z, centres, cfg.algo_section.dec_nu)
    unit = lambda v: v / (jnp.linalg.norm(v, axis=-1, keepdims=True) + 1e-8)  # noqa: E731
    probe = 1e-6 * unit(noise)
    g = jax.grad(
        lambda r: losses.vat_loss(assigner_params, agent.assigner, x, q, r, cfg.algo_section.dec_nu)
    )(probe)
    return cfg.algo_section.vat_eps * unit(jax.lax.stop_gradient(g))


def assigner_step(
    state: SOCState, key: jax.Array, phase: jax.Array, agent: Agent, cfg: Config
) -> tuple[SOCState, Metrics]:
    """`assigner_updates` DEC minibatch updates on the newest `assigner_window` transitions.

    The DEC target P is computed once per window (DEC's periodic target update) and held constant.
    `phase` is the window index, shared by all seeds, so the k-means re-fit every `kmeans_every`
    updates is a real branch under vmap.
    """
    x, data = _window_inputs(state, cfg)
    z, centres = agent.assigner.apply(state.assigner.params, x, method=Assigner.encode)
    q_window = clustering.soft_assignment(z, centres, cfg.algo_section.dec_nu)
    if cfg.algo_section.dec_balance_iterations > 0:
        p_window = clustering.balanced_target(q_window, cfg.algo_section.dec_balance_iterations)
    else:
        p_window = clustering.target_distribution(q_window)
    weights = losses.AssignerWeights(
        cfg.algo_section.lambda_kl,
        cfg.algo_section.lambda_rec,
        cfg.algo_section.lambda_vat,
        cfg.algo_section.lambda_act,
        cfg.algo_section.lambda_sparsity,
        cfg.algo_section.lambda_variance,
    )

    def one_update(carry, inputs):
        params, opt, skips = carry
        i, k_step = inputs
        k_idx, k_pair, k_noise = jax.random.split(k_step, 3)
        idx = jax.random.randint(k_idx, (cfg.algo_section.assigner_batch,), 0, x.shape[0])
        pair = jax.random.permutation(k_pair, cfg.algo_section.assigner_batch)
        xb, ob = x[idx], data.obs[idx]
        mu, log_std = _policy_distribution(state, ob, data.option[idx], agent, cfg)
        d_act = gaussian_sym_kl(mu, log_std, mu[pair], log_std[pair])
        noise = vat_noise(k_noise, params, agent, xb, cfg)
        (_, metrics), g = jax.value_and_grad(losses.assigner_loss, has_aux=True)(
            params,
            agent.assigner,
            xb,
            p_window[idx],
            noise,
            pair,
            d_act,
            weights,
            cfg.algo_section.dec_nu,
        )
        params, opt, ok = nonfinite.apply_keeping_finite(agent.assigner_tx, g, opt, params)
        refit = (
            phase * cfg.algo_section.assigner_updates + i + 1
        ) % cfg.algo_section.kmeans_every == 0
        params = jax.lax.cond(
            refit, lambda q: _refit_centres(q, agent, x, None, cfg), lambda q: q, params
        )
        skipped = {"assigner/nonfinite": (~ok).astype(jnp.float32)}
        return (params, opt, _skips_after(skips, ok)), {**metrics, **skipped}

    a = state.assigner
    steps = (
        jnp.arange(cfg.algo_section.assigner_updates),
        jax.random.split(key, cfg.algo_section.assigner_updates),
    )
    (params, opt, skips), metrics = jax.lax.scan(
        one_update, (a.params, a.opt, a.consecutive_skips), steps
    )
    assigner = a.replace(
        params=params,
        opt=opt,
        updates=a.updates + cfg.algo_section.assigner_updates,
        consecutive_skips=skips,
    )
    return state.replace(assigner=assigner), jax.tree.map(jnp.mean, metrics)
