"""What the cost scripts share: XLA's FLOP count of a compiled program, and a replay buffer of
random transitions to time updates on (an update's cost does not depend on the data)."""

from __future__ import annotations

from typing import Any


def compiled_flops(compiled: Any) -> float:
    """XLA's FLOP count of a compiled program. A loop body is counted once, whatever its trip
    count, so count one step compiled alone rather than a scan of them."""
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost  # one dict per device on some jax versions
    return float(cost.get("flops", 0.0))  # absent where the program does no arithmetic


def random_fill(buffer: Any, size: int, bound: float | None = None) -> Any:
    """`buffer` with every float leaf standard normal (clipped to +-bound when given, e.g. to keep
    actions in range) and `size` transitions marked as stored; integer leaves are kept."""
    import jax
    import jax.numpy as jnp

    def fill(x):
        if x.dtype != jnp.float32:
            return x
        noise = jax.random.normal(jax.random.key(1), x.shape)
        return noise if bound is None else jnp.clip(noise, -bound, bound)

    data = jax.tree.map(fill, buffer.data)
    return buffer.replace(data=data, size=jnp.asarray(size, buffer.size.dtype))
