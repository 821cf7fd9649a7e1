"""One PPOC update from a rollout: GAE and the old log-probabilities from the networks that
collected it, then `num_epochs` passes of `num_minibatches` clipped gradient steps."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from soc_jax import options
from soc_jax.algos import nonfinite
from soc_jax.algos.on_policy.acting import network_inputs
from soc_jax.algos.on_policy.losses import option_bootstrap
from soc_jax.algos.on_policy.types import OptionCriticState, RolloutStep
from soc_jax.algos.ppoc import losses as losses_lib
from soc_jax.algos.ppoc.networks import PPOCNets
from soc_jax.networks import tanh_gaussian_log_prob
from soc_jax.types import Metrics


def prepare(
    state: OptionCriticState,
    rollout: RolloutStep,
    nets: PPOCNets,
    section,
    gamma: float,
    normalize: bool,
) -> tuple[losses_lib.Minibatch, Metrics]:
    """The rollout [T, N] as rows [T * N] with its advantages, returns and old log-probs.

    They are computed once, under the statistics the update normalises with, so the first
    minibatch's ratios are exactly 1, as PPO's pi_old assumes.
    """
    params = state.params
    x = network_inputs(state.stats, rollout.obs, normalize)
    x_next = network_inputs(state.stats, rollout.next_obs, normalize)
    q, _, mu, log_std = nets.apply(params, x)
    logits = nets.option_logits(params, x)
    q_next = nets.option_value.apply(params.option_value, x_next)
    beta_next = nets.termination.apply(params.termination, x_next)
    v_next = losses_lib.option_policy_value(q_next, nets.option_logits(params, x_next))
    bootstrap = option_bootstrap(q_next, beta_next, rollout.option, v_next)
    advantages, returns = losses_lib.gae(
        rollout.reward,
        rollout.terminal,
        rollout.episode_end,
        options.active(q, rollout.option),
        bootstrap,
        gamma,
        section.gae_lambda,
    )
    option_advantages = returns - losses_lib.option_policy_value(q, logits)
    old_log_prob = tanh_gaussian_log_prob(
        rollout.pre_tanh,
        options.active_row(mu, rollout.option),
        options.active_row(log_std, rollout.option),
    )
    rows = lambda a: a.reshape((-1,) + a.shape[2:])  # noqa: E731  [T, N, ...] -> [T * N, ...]
    new_option = rows(rollout.new_option)
    batch = losses_lib.Minibatch(
        x=rows(x),
        pre_tanh=rows(rollout.pre_tanh),
        option=rows(rollout.option),
        prev_option=rows(rollout.prev_option),
        episode_start=rows(rollout.episode_start),
        new_option=new_option,
        old_log_prob=rows(old_log_prob),
        old_option_log_prob=rows(
            options.active(jax.nn.log_softmax(logits, axis=-1), rollout.option)
        ),
        advantage=losses_lib.normalized(rows(advantages), jnp.ones_like(new_option)),
        option_advantage=losses_lib.normalized(rows(option_advantages), new_option),
        returns=rows(returns),
    )
    figures = {
        "loss/return_mean": jnp.mean(returns),
        "loss/advantage_abs": jnp.mean(jnp.abs(advantages)),
    }
    return jax.tree.map(jax.lax.stop_gradient, batch), figures


def update_step(
    state: OptionCriticState,
    rollout: RolloutStep,
    nets: PPOCNets,
    section,
    gamma: float,
    normalize: bool,
) -> tuple[OptionCriticState, Metrics]:
    batch, figures = prepare(state, rollout, nets, section, gamma, normalize)
    rows = batch.x.shape[0]
    m = section.num_minibatches
    key, k_perm = jax.random.split(state.key)
    order = jax.vmap(lambda k: jax.random.permutation(k, rows))(
        jax.random.split(k_perm, section.num_epochs)
    ).reshape(section.num_epochs * m, rows // m)

    def loss_fn(params, mb: losses_lib.Minibatch):
        q, beta, mu, log_std = nets.apply(params, mb.x)
        parts = losses_lib.ppoc_losses(
            q, beta, nets.option_logits(params, mb.x), mu, log_std, mb, section.clip, section.xi
        )
        total = (
            parts["policy_loss"]
            + parts["option_policy_loss"]
            + section.value_loss_weight * parts["value_loss"]
            + parts["termination_loss"]
            - section.entropy_weight * parts["entropy"]
            - section.option_entropy_weight * parts["option_entropy"]
        )
        return total, parts

    def minibatch_step(carry, idx):
        params, opt, counters = carry
        mb = jax.tree.map(lambda a: a[idx], batch)
        (total, parts), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, mb)
        params, opt, finite = nonfinite.apply_if_finite(nets.tx, total, grads, opt, params)
        counters = nonfinite.count_skips(counters, finite)
        return (params, opt, counters), {**parts, "total": total, "skipped": ~finite}

    (params, opt, counters), steps = jax.lax.scan(
        minibatch_step, (state.params, state.opt, state.counters), order
    )
    skipped = steps.pop("skipped")
    metrics = {
        **{f"loss/{k}": jnp.mean(v) for k, v in steps.items()},
        **figures,
        "nonfinite/total": jnp.sum(skipped.astype(jnp.float32)),
    }
    new_state = state.replace(key=key, params=params, opt=opt, counters=counters)
    return new_state, metrics
