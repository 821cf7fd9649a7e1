"""AdInfoHRL's updates: TD3's critic step, the delayed actor step (DPG of each sample's assigned
option) with the Polyak targets, and the option network's step on the on-policy window. Each
skips itself where anything is non-finite."""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp
import optax

from soc_jax.algos import nonfinite
from soc_jax.algos.adinfohrl import losses
from soc_jax.algos.adinfohrl.acting import (
    network_inputs,
    option_actions_and_gating_values,
    option_actions_and_values,
)
from soc_jax.algos.adinfohrl.networks import AdInfoHRLNets, AdInfoHRLParams
from soc_jax.algos.adinfohrl.types import AdInfoHRLState, Step
from soc_jax.options import active_row
from soc_jax.types import Metrics, RunningStats


@flax.struct.dataclass
class NextOptions:
    """What the TD3 target reads at s' before its draws: every option's target action mu'_o(s')
    [B, K, A] and the target gating's logits Q'_1(s', mu'_o(s')) [B, K]."""

    actions: jax.Array
    gating: jax.Array


def next_options(
    target: AdInfoHRLParams, stats: RunningStats, next_obs: jax.Array, nets, normalize: bool
) -> NextOptions:
    x_next = network_inputs(stats, next_obs, normalize)
    return NextOptions(*option_actions_and_gating_values(nets, target, x_next))


def td3_targets(
    target: AdInfoHRLParams,
    stats: RunningStats,
    batch: Step,
    key: jax.Array,
    nets: AdInfoHRLNets,
    section,
    gamma: float,
    normalize: bool,
    options: NextOptions | None = None,
) -> jax.Array:
    """y [B]: the next option drawn from the target gating, its target actor's action smoothed
    by clipped noise, the twin target critics' minimum. `options`: the batch's `next_options`
    where they were computed before (None: computed here)."""
    if options is None:
        options = next_options(target, stats, batch.next_obs, nets, normalize)
    k_option, k_noise = jax.random.split(key)
    next_option = jax.random.categorical(k_option, losses.gating_log_probs(options.gating), axis=-1)
    a_next = losses.smoothed_target_action(
        k_noise,
        active_row(options.actions, next_option),
        section.target_noise,
        section.noise_clip,
    )
    x_next = network_inputs(stats, batch.next_obs, normalize)
    q_twin = nets.critic.apply(target.critic, x_next, a_next)
    return losses.td3_target(batch.reward, batch.terminal, q_twin, gamma)


def critic_step(
    state: AdInfoHRLState, batch: Step, key: jax.Array, nets, section, gamma, normalize
) -> tuple[AdInfoHRLState, Metrics]:
    y = td3_targets(state.target, state.stats, batch, key, nets, section, gamma, normalize)
    x = network_inputs(state.stats, batch.obs, normalize)

    def loss_fn(critic):
        q = nets.critic.apply(critic, x, batch.action)
        return losses.critic_loss(q, y), q

    (loss, q), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params.critic)
    critic, opt, finite = nonfinite.apply_if_finite(
        nets.critic_tx, loss, grads, state.critic_opt, state.params.critic
    )
    new_state = state.replace(
        params=state.params.replace(critic=critic),
        critic_opt=opt,
        counters=nonfinite.count_skips(state.counters, finite),
    )
    return new_state, {
        "critic/loss": loss,
        "critic/q_mean": jnp.mean(q),
        "critic/target_mean": jnp.mean(y),
        "nonfinite/critic": (~finite).astype(jnp.float32),
    }


def assigned_options(params: AdInfoHRLParams, x: jax.Array, action: jax.Array, nets) -> jax.Array:
    """argmax_o p(o | s, a): the option whose actor a sample trains. [B] int32."""
    logits = nets.option.apply(params.option, jnp.concatenate([x, action], axis=-1))
    return jnp.argmax(logits, axis=-1).astype(jnp.int32)


def actor_step(
    state: AdInfoHRLState, batch: Step, nets, section, normalize
) -> tuple[AdInfoHRLState, Metrics]:
    """One DPG step of every actor on the samples assigned to it, then the Polyak targets."""
    x = network_inputs(state.stats, batch.obs, normalize)
    option = assigned_options(state.params, x, batch.action, nets)

    def loss_fn(actor):
        mu = nets.assigned_actions(actor, x, option)
        return losses.actor_loss(nets.first_critic(state.params.critic, x, mu))

    loss, grads = jax.value_and_grad(loss_fn)(state.params.actor)
    actor, opt, finite = nonfinite.apply_if_finite(
        nets.actor_tx, loss, grads, state.actor_opt, state.params.actor
    )
    params = state.params.replace(actor=actor)
    target = state.target.replace(
        actor=optax.incremental_update(params.actor, state.target.actor, section.tau),
        critic=optax.incremental_update(params.critic, state.target.critic, section.tau),
    )
    new_state = state.replace(
        params=params,
        target=nonfinite.select(finite, target, state.target),
        actor_opt=opt,
        counters=nonfinite.count_skips(state.counters, finite, counts_as_step=False),
    )
    usage = jnp.mean(jax.nn.one_hot(option, nets.num_options), axis=0)
    return new_state, {
        "actor/loss": loss,
        "actor/assigned_usage_min": jnp.min(usage),
        "nonfinite/actor": (~finite).astype(jnp.float32),
    }


@flax.struct.dataclass
class WindowTargets:
    """Per transition of the on-policy window, what its advantage reads from networks that do
    not move while the option network trains on it (the targets change only in actor steps):
    the next options' values at s' and V(s). [W]-leading."""

    next: NextOptions
    value: jax.Array


def window_targets(
    target: AdInfoHRLParams, stats: RunningStats, window: Step, nets, normalize: bool
) -> WindowTargets:
    """Once per window instead of once per minibatch row: the option network's minibatches
    draw each transition about option_updates * option_batch_size / option_window = 40 times,
    and every draw would repeat these all-option passes."""
    x = network_inputs(stats, window.obs, normalize)
    _, q_twin = option_actions_and_values(nets, target, x)
    return WindowTargets(
        next=next_options(target, stats, window.next_obs, nets, normalize),
        value=losses.state_value(q_twin),
    )


def option_step(
    state: AdInfoHRLState,
    batch: Step,
    targets: WindowTargets,
    key: jax.Array,
    nets,
    section,
    gamma,
    normalize,
) -> tuple[AdInfoHRLState, Metrics]:
    """One step of the option network on the advantage-weighted information objective with VAT;
    A = y - V(s) from the target networks, with `targets` the batch's rows of the window's
    `window_targets`. y's draws (next option, smoothing noise) are fresh at every step."""
    k_target, k_vat = jax.random.split(key)
    y = td3_targets(
        state.target, state.stats, batch, k_target, nets, section, gamma, normalize, targets.next
    )
    x = network_inputs(state.stats, batch.obs, normalize)
    advantage = y - targets.value
    weights = losses.advantage_weights(advantage, batch.log_behaviour)
    sa = jnp.concatenate([x, batch.action], axis=-1)
    perturbed = losses.vat_inputs(k_vat, sa, section.vat_noise)

    def loss_fn(option_params):
        logits = nets.option.apply(option_params, sa)
        perturbed_logits = nets.option.apply(option_params, perturbed)
        return losses.option_loss(
            logits,
            perturbed_logits,
            jax.lax.stop_gradient(weights),
            section.mi_weight,
            section.marginal_entropy_weight,
            section.vat_weight,
        )

    (loss, parts), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params.option)
    option, opt, finite = nonfinite.apply_if_finite(
        nets.option_tx, loss, grads, state.option_opt, state.params.option
    )
    new_state = state.replace(
        params=state.params.replace(option=option),
        option_opt=opt,
        counters=nonfinite.count_skips(state.counters, finite, counts_as_step=False),
    )
    return new_state, {
        "option/loss": loss,
        **{f"option/{k}": v for k, v in parts.items()},
        "option/advantage_mean": jnp.mean(advantage),
        "nonfinite/option": (~finite).astype(jnp.float32),
    }
