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


def dec_options(assigner_params: Any, assigner: Assigner, x: jax.Array, nu: float) -> jax.Array:
    """argmax_w q(w | s, a): the cluster of each normalised [s, a]. x [B, D] -> [B] int32."""
    z, centres = assigner.apply(assigner_params, x, method=Assigner.encode)
    return jnp.argmax(clustering.soft_assignment(z, centres, nu), axis=-1).astype(jnp.int32)


def training_options(executed: jax.Array, dec: jax.Array, use_dec: jax.Array) -> jax.Array:
    """The option each tuple trains: its DEC cluster once the assigner is ready, else the executed.

    `option_assignment=executed` passes use_dec=False always.
    """
    return jnp.where(use_dec, dec, executed)
