"""A functional ring buffer of transitions that lives inside the jitted, vmapped state."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from soc_jax.types import BufferState, Transition


def init_buffer(example: Transition, capacity: int) -> BufferState:
    """Preallocate `capacity` slots shaped like one unbatched `example` transition."""
    data = jax.tree.map(
        lambda x: jnp.zeros((capacity,) + jnp.shape(x), jnp.asarray(x).dtype), example
    )
    return BufferState(data=data, position=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32))


def capacity_of(buffer: BufferState) -> int:
    return buffer.data.reward.shape[0]


def add(buffer: BufferState, batch: Transition) -> BufferState:
    """Writes a [N]-leading batch at the write position, wrapping past capacity (oldest lost)."""
    capacity = capacity_of(buffer)
    n = batch.reward.shape[0]
    idx = (buffer.position + jnp.arange(n)) % capacity
    data = jax.tree.map(
        lambda store, x: store.at[idx].set(x.astype(store.dtype)), buffer.data, batch
    )
    return BufferState(
        data=data,
        position=(buffer.position + n) % capacity,
        size=jnp.minimum(buffer.size + n, capacity),
    )


def sample(buffer: BufferState, key: jax.Array, batch_size: int) -> Transition:
    """Uniform minibatch (with replacement) over the filled slots only."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree.map(lambda x: x[idx], buffer.data)


def newest_indices(buffer: BufferState, n: int) -> jax.Array:
    """Slot indices of the newest `n` transitions, oldest first."""
    return (buffer.position - n + jnp.arange(n)) % capacity_of(buffer)


def newest(buffer: BufferState, n: int) -> Transition:
    """The newest `n` transitions in arrival order (the assigner's semi-on-policy window)."""
    idx = newest_indices(buffer, n)
    return jax.tree.map(lambda x: x[idx], buffer.data)
