"""SOC's option variants, each chosen once from the config when the agent is built (`make_agent`).

The traced code (`update.py`, `targets.py`, `losses.py`, `rollout.py`) reads an `Agent`'s
`Variants`: a function to call or a flag fixed at trace time, never a config string. Each field
names the key that chooses it; `soc_jax.algos.soc.config` documents the keys and their presets.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from soc_jax.algos.soc import policy_over_options, targets


def assigned_termination(option: jax.Array, pi_next: jax.Array):
    """`termination_option=assigned`: each tuple trains its assigned option's beta(s')."""
    del pi_next
    return option, None


def uniform_termination(option: jax.Array, pi_next: jax.Array):
    """`termination_option=uniform`: every option's beta(s'), each with weight 1/K."""
    del option
    return None, jnp.full_like(pi_next, 1.0 / pi_next.shape[-1])


def raw_termination_values(q_next, v_next, pi_next, bias, temperature):
    """`termination_advantage=raw`: the advantage Q_Omega - V_Omega as the targets give it."""
    del pi_next, bias, temperature
    return q_next, v_next


def assigned_head(option: jax.Array, y: jax.Array) -> jax.Array:
    """`critic_heads=assigned` (the paper): only the assigned option's head regresses on y."""
    return jax.nn.one_hot(option, y.shape[-1])


def every_head(option: jax.Array, y: jax.Array) -> jax.Array:
    """`critic_heads=all`: every head regresses on its own option's target (intra-option)."""
    del option
    return jnp.ones_like(y)


def keep_bias(bias, logits, option, rate):
    """The usage bias stays as the updates left it (`option_usage_states=recent`)."""
    del logits, option, rate
    return bias


def sinkhorn_bias(bias, logits, option, rate):
    """A Sinkhorn step on the envs' current logits (`option_usage_rule=sinkhorn`)."""
    del option
    return policy_over_options.sinkhorn_step(bias, logits, rate)


def dual_bias(bias, logits, option, rate):
    """Dual ascent on the executed options' shares (`option_usage_rule=dual`)."""
    del logits
    return policy_over_options.balance_step(bias, option, rate)


TERMINATION_TARGETS = {"assigned": assigned_termination, "uniform": uniform_termination}
TERMINATION_VALUES = {"raw": raw_termination_values, "adjusted": targets.chosen_by_values}
HEAD_MASKS = {"assigned": assigned_head, "all": every_head}


@dataclasses.dataclass(frozen=True)
class Variants:
    # option_assignment=dec, K > 1: the DEC assigner is trained and picks w_t of each tuple.
    trains_by_cluster: bool
    # termination_option: (option [B], pi_next [B, K]) -> (option | None, weights | None).
    termination_targets: Callable
    # termination_advantage: (q, v, pi, bias, T) -> the (Q, V) whose difference trains beta.
    termination_values: Callable
    relative_termination_reg: bool  # termination_reg_mode=relative
    # option_duration_scope=each: one deliberation cost and acting beta per option.
    per_option_duration: bool
    # critic_heads: (option [B], y [B, K]) -> the critic's head mask [B, K].
    head_mask: Callable
    # (bias, logits, option, rate) -> the usage bias after an env step.
    acting_bias_step: Callable
    # option_usage_states=recent: the bias is set from recent states before each env-batch step.
    recent_usage_states: bool
    adversarial_vat: bool  # vat_mode=adversarial: Miyato's power-iteration perturbation


def from_section(section: Any, has_options: bool) -> Variants:
    """The variants an SOC config section chooses; `has_options` is K > 1."""
    sinkhorn = section.option_usage_rule == "sinkhorn"
    recent = section.option_usage_states == "recent"
    if sinkhorn and recent:
        acting_bias_step = keep_bias
    else:
        acting_bias_step = sinkhorn_bias if sinkhorn else dual_bias
    return Variants(
        trains_by_cluster=section.option_assignment == "dec" and has_options,
        termination_targets=TERMINATION_TARGETS[section.termination_option],
        termination_values=TERMINATION_VALUES[section.termination_advantage],
        relative_termination_reg=section.termination_reg_mode == "relative",
        per_option_duration=section.option_duration_scope == "each",
        head_mask=HEAD_MASKS[section.critic_heads],
        acting_bias_step=acting_bias_step,
        recent_usage_states=recent,
        adversarial_vat=section.vat_mode == "adversarial",
    )
