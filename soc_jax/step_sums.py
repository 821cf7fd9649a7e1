"""The sums an env step of any algorithm reports, and the exact training figures of a chunk's
sums: ratios of totals, so that a chunk's mean episode return or option duration does not
depend on how its steps fall into episodes."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from soc_jax.types import Metrics


def step_sums(
    *,
    option: jax.Array,
    num_options: int,
    option_ends: jax.Array,
    option_end_steps: jax.Array,
    episode_ends: jax.Array,
    episode_return: jax.Array,
    reward: jax.Array,
) -> Metrics:
    """`sum/*` of one env-batch step. option [N] int32 (the acting option at s_t), option_ends
    [N] (options that ended at this step), option_end_steps [N] (the steps each ended option ran,
    0 elsewhere), episode_ends [N], episode_return [N] (the running return, counted where the
    episode ends), reward [N]."""
    ends = episode_ends.astype(jnp.float32)
    return {
        "sum/option_ends": jnp.sum(option_ends.astype(jnp.float32)),
        "sum/option_end_steps": jnp.sum(option_end_steps.astype(jnp.float32)),
        "sum/episode_ends": jnp.sum(ends),
        "sum/episode_return": jnp.sum(ends * episode_return),
        "sum/reward": jnp.sum(reward),
        "sum/steps": jnp.asarray(option.shape[0], jnp.float32),
        **{f"sum/usage_{w}": jnp.sum(option == w).astype(jnp.float32) for w in range(num_options)},
    }


def training_figures(total: Metrics, num_options: int) -> Metrics:
    """The train/* and options/* figures of a chunk's summed `sum/*` metrics."""
    return {
        "train/episode_return": ratio(total["sum/episode_return"], total["sum/episode_ends"]),
        "train/episodes": total["sum/episode_ends"],
        "train/reward_per_step": ratio(total["sum/reward"], total["sum/steps"]),
        "options/duration": ratio(total["sum/option_end_steps"], total["sum/option_ends"]),
        **{
            f"options/usage_{w}": ratio(total[f"sum/usage_{w}"], total["sum/steps"])
            for w in range(num_options)
        },
    }


def ratio(a: jax.Array, b: jax.Array) -> jax.Array:
    """a / b, NaN where nothing was counted."""
    return jnp.where(b > 0, a / jnp.maximum(b, 1e-8), jnp.nan)
