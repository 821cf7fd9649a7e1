"""One option-critic update from a rollout: n-step option returns bootstrapped from the target
networks, one gradient step on the summed losses, skipped where anything is non-finite."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from soc_jax.algos import nonfinite
from soc_jax.algos.on_policy.acting import network_inputs
from soc_jax.algos.on_policy.losses import option_bootstrap
from soc_jax.algos.on_policy.networks import OptionCriticNets
from soc_jax.algos.on_policy.types import OptionCriticState, RolloutStep
from soc_jax.algos.option_critic import losses as losses_lib
from soc_jax.types import Metrics


def rollout_returns(
    state: OptionCriticState,
    rollout: RolloutStep,
    nets: OptionCriticNets,
    gamma: float,
    normalize: bool,
) -> jax.Array:
    """G [T, N] of a rollout [T, N], bootstrapped with U(s', w) of the target networks."""
    x_next = network_inputs(state.stats, rollout.next_obs, normalize)
    q_next = nets.option_value.apply(state.target.option_value, x_next)
    beta_next = nets.termination.apply(state.target.termination, x_next)
    bootstrap = option_bootstrap(q_next, beta_next, rollout.option)
    return losses_lib.n_step_option_returns(
        rollout.reward, rollout.terminal, rollout.episode_end, bootstrap, gamma
    )


def update_step(
    state: OptionCriticState,
    rollout: RolloutStep,
    nets: OptionCriticNets,
    section,
    gamma: float,
    normalize: bool,
) -> tuple[OptionCriticState, Metrics]:
    returns = rollout_returns(state, rollout, nets, gamma, normalize).reshape(-1)
    flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), rollout)
    x = network_inputs(state.stats, flat.obs, normalize)

    def loss_fn(params):
        q, beta, mu, log_std = nets.apply(params, x)
        parts = losses_lib.option_critic_losses(
            q,
            beta,
            mu,
            log_std,
            flat.pre_tanh,
            flat.option,
            flat.prev_option,
            flat.episode_start,
            returns,
            section.epsilon,
            section.xi,
            section.entropy_weight,
        )
        total = (
            parts["policy_loss"]
            + section.value_loss_weight * parts["value_loss"]
            + parts["termination_loss"]
        )
        return total, parts

    (total, parts), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
    params, opt, finite = nonfinite.apply_if_finite(nets.tx, total, grads, state.opt, state.params)
    counters = nonfinite.count_skips(state.counters, finite)
    copy = finite & (counters.step % section.target_every == 0)
    target = jax.tree.map(lambda p, t: jnp.where(copy, p, t), params, state.target)
    new_state = state.replace(params=params, target=target, opt=opt, counters=counters)
    metrics = {
        **{f"loss/{k}": v for k, v in parts.items()},
        "loss/total": total,
        "loss/return_mean": jnp.mean(returns),
        "nonfinite/total": (~finite).astype(jnp.float32),
    }
    return new_state, metrics
