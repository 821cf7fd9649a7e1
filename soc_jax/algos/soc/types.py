"""SOC's containers: its parameters, the DEC assigner's and the deliberation cost's states, and
the whole training state. Every leaf is an array, so all of it can be jitted, vmapped and
checkpointed."""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import optax

from soc_jax.types import BufferState, Counters, RunningStats


@flax.struct.dataclass
class Params:
    """What the main optimizer updates, in one gradient step."""

    policy: Any  # pi(a | s, w), all K options in one module
    critic: Any  # Q_i(s, a) -> R^K, two-member ensemble (leading axis 2)
    termination: Any  # beta(s) in (0, 1)^K
    log_alpha: jax.Array  # [K], one temperature per option
    # [K] bias on pi_Omega's logits, a dual variable of the usage target (option_usage_balance
    # > 0 only; the optimizer leaves it alone, acting moves it).
    option_bias: Any = None


@flax.struct.dataclass
class AssignerState:
    """The DEC option assigner: trained on its own schedule and data, so it owns its optimizer."""

    params: Any  # encoder, decoder and centres u [K, d]
    opt: optax.OptState
    updates: jax.Array  # [] int32, assigner minibatch updates so far
    ready: jax.Array  # [] bool, pre-trained and centres seeded by k-means
    # [] int32, the latest minibatch steps skipped in a row as non-finite: the host loop stops
    # at max_nonfinite, as it does for the updates (Counters.consecutive_nonfinite).
    consecutive_skips: jax.Array


@flax.struct.dataclass
class DeliberationState:
    """The learned deliberation cost (`target_option_duration` > 0) and its advantage scale.
    xi, acting_beta and acting_weight are [K], one per option, with `option_duration_scope=each`."""

    xi: jax.Array  # [] >= 0 (or [K] of any sign), in units of the advantage's running std
    adv_sq: jax.Array  # [] running (EMA) mean of the squared termination advantage
    adv_weight: jax.Array  # [] the EMA's total weight, so adv_sq / adv_weight is unbiased
    # [] running (EMA) mean of the acting option's beta(s') over the envs' live steps, and its
    # weight: the end probability of the options the agent runs now, which xi is tuned on.
    acting_beta: jax.Array
    acting_weight: jax.Array


@flax.struct.dataclass
class SOCState:
    """Everything that changes during training; it is the checkpoint. Leading axis = seeds."""

    params: Params
    target_critic: Any
    opt: optax.OptState
    assigner: AssignerState
    buffer: BufferState
    stats: RunningStats
    env: Any  # envs.EnvState, leading [num_envs]
    option: jax.Array  # [num_envs] int32, the active option
    option_steps: jax.Array  # [num_envs] int32, steps the active option has run
    episode_return: jax.Array  # [num_envs], return of the running episode
    key: jax.Array  # typed key; the only stored key
    counters: Counters
    # Present only with the features that need it (None keeps older checkpoints restorable).
    deliberation: DeliberationState | None = None
