"""Which option each stored tuple trains (`option_assignment`): the DEC cluster of its (s, a)
once the assigner is ready, else the option that executed."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from soc_jax import normalization
from soc_jax.algos.soc import clustering
from soc_jax.algos.soc.networks import Assigner


def assigner_features(
    stats: Any, obs: jax.Array, action: jax.Array, assigner_input: str
) -> jax.Array:
    """The assigner's input x: normalise([s, a]), or normalise(s) with `assigner_input=state`
    (the running statistics cover [s, a]; s is their leading part)."""
    x = obs if assigner_input == "state" else jnp.concatenate([obs, action], axis=-1)
    return normalization.normalize(stats, x)


def dec_options(
    assigner_params: Any, assigner: Assigner, x: jax.Array, nu: float, balance_iterations: int = 0
) -> jax.Array:
    """The cluster of each normalised [s, a]: argmax_w q(w | s, a), or with
    `balance_iterations` > 0 the argmax of the batch's `clustering.balanced_target`, so that
    each option trains on about 1/K of the batch. x [B, D] -> [B] int32."""
    z, centres = assigner.apply(assigner_params, x, method=Assigner.encode)
    q = clustering.soft_assignment(z, centres, nu)
    if balance_iterations > 0:
        q = clustering.balanced_target(q, balance_iterations)
    return jnp.argmax(q, axis=-1).astype(jnp.int32)


def training_options(executed: jax.Array, dec: jax.Array, use_dec: jax.Array) -> jax.Array:
    """The option each tuple trains: its DEC cluster once the assigner is ready, else the executed.

    `option_assignment=executed` passes use_dec=False always.
    """
    return jnp.where(use_dec, dec, executed)
