"""Each row of a batch through its own option's network only, in fixed shapes.

The actor step trains, for every replayed sample, only the actor of the option assigned to it.
Applying all K actors to every row and picking one wastes K - 1 of every K forward and backward
passes: at K = 4 on hopper that was about a quarter of a transition's arithmetic
(docs/baselines.md, "Where AdInfoHRL's time goes"). Here the rows are grouped by
option into tiles of `tile` rows, each group starting a fresh tile, and each tile goes through
the one network its rows belong to, so the work is about B + K * tile rows, not K * B. The rows
a group leaves empty in its last tile are padding, never read back, so no gradient reaches them:
the result and its gradient are those of the dense form, up to float rounding.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp


def default_tile(batch: int, num_options: int) -> int:
    """ceil(B / 2K) rows: the padding is then at most half a batch, and there are no more than
    about 3K tiles, each a matmul of reasonable size."""
    return max(1, -(-batch // (2 * num_options)))


def tile_count(batch: int, num_options: int, tile: int) -> int:
    """The most tiles K groups with sizes summing to `batch` can fill when each group starts a
    fresh tile: sum_o ceil(n_o / tile) <= floor((batch + K (tile - 1)) / tile)."""
    return (batch + num_options * (tile - 1)) // tile


def layout(option: jax.Array, num_options: int, tile: int) -> tuple[jax.Array, jax.Array]:
    """(slot [B], tile_option [T]): the padded row each row goes to, and the option of each
    tile (tiles past the last group hold only padding and take the last option)."""
    one_hot = jax.nn.one_hot(option, num_options, dtype=jnp.int32)
    rank = jnp.sum((jnp.cumsum(one_hot, axis=0) - one_hot) * one_hot, axis=-1)
    tiles_per_option = -(-jnp.sum(one_hot, axis=0) // tile)
    tile_ends = jnp.cumsum(tiles_per_option)
    first_tile = tile_ends - tiles_per_option
    slot = first_tile[option] * tile + rank
    tiles = jnp.arange(tile_count(option.shape[0], num_options, tile))
    tile_option = jnp.minimum(jnp.searchsorted(tile_ends, tiles, side="right"), num_options - 1)
    return slot, tile_option


def routed_apply(
    apply_one: Callable[[Any, jax.Array], jax.Array],
    stacked_params: Any,
    x: jax.Array,
    option: jax.Array,
    tile: int | None = None,
) -> jax.Array:
    """apply_one(params_o, rows) of each row x_i at its own option o_i, where `stacked_params`
    holds the K networks' parameters along each leaf's first axis.
    x [B, D], option [B] -> [B, ...]."""
    num_options = jax.tree.leaves(stacked_params)[0].shape[0]
    batch = x.shape[0]
    tile = default_tile(batch, num_options) if tile is None else tile
    slot, tile_option = layout(option, num_options, tile)
    num_tiles = tile_option.shape[0]
    rows = jnp.zeros((num_tiles * tile,) + x.shape[1:], x.dtype).at[slot].set(x)
    params = jax.tree.map(lambda p: p[tile_option], stacked_params)
    out = jax.vmap(apply_one)(params, rows.reshape((num_tiles, tile) + x.shape[1:]))
    return out.reshape((num_tiles * tile,) + out.shape[2:])[slot]
