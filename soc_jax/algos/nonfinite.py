"""The optimiser step that every algorithm skips where a loss or a gradient is not finite.

`optax.apply_if_finite` does not fit: it looks at the gradients only (a non-finite loss with
finite gradients would still step), it gives up and applies the step after
`max_consecutive_errors`, its state wraps the optimiser's (a new checkpoint layout), and SOC
skips one joint step when any of its several losses fails. Skipping here keeps the parameters
and the optimiser state exactly, and the `Counters` record it for the host loop's stop rule.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import optax

from soc_jax.types import Counters


def all_finite(tree: Any) -> jax.Array:
    """[] bool: no leaf of `tree` holds a NaN or an infinity (true of a tree without leaves)."""
    leaves = jax.tree.leaves(tree)
    if not leaves:
        return jnp.asarray(True)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


def select(pred: jax.Array, on_true: Any, on_false: Any) -> Any:
    """`on_true` where `pred` holds, else `on_false`, leaf by leaf of two same-shaped trees."""
    return jax.tree.map(lambda a, b: jnp.where(pred, a, b), on_true, on_false)


def apply_where(
    finite: jax.Array, tx: optax.GradientTransformation, grads: Any, opt_state: Any, params: Any
) -> tuple[Any, Any]:
    """(params, opt_state) after one step of `tx`, or both unchanged where not `finite`."""
    updates, new_opt_state = tx.update(grads, opt_state, params)
    stepped = (optax.apply_updates(params, updates), new_opt_state)
    return select(finite, stepped, (params, opt_state))


def apply_keeping_finite(
    tx: optax.GradientTransformation, grads: Any, opt_state: Any, params: Any
) -> tuple[Any, Any, jax.Array]:
    """(params, opt_state, ok []): one step of `tx`, skipped unless the gradients and the
    parameters it gives are finite. A learning rate large enough turns finite gradients into
    infinite parameters, which no check of the gradients sees."""
    updates, new_opt_state = tx.update(grads, opt_state, params)
    new_params = optax.apply_updates(params, updates)
    ok = all_finite(grads) & all_finite(new_params) & all_finite(new_opt_state)
    return *select(ok, (new_params, new_opt_state), (params, opt_state)), ok


def apply_if_finite(
    tx: optax.GradientTransformation, loss: jax.Array, grads: Any, opt_state: Any, params: Any
) -> tuple[Any, Any, jax.Array]:
    """(params, opt_state, finite []): one step of `tx`, skipped where `loss` or a gradient is
    not finite."""
    finite = jnp.isfinite(loss) & all_finite(grads)
    return *apply_where(finite, tx, grads, opt_state, params), finite


def count_skips(counters: Counters, finite: jax.Array, counts_as_step: bool = True) -> Counters:
    """`counters` after an update that was skipped where not `finite`; `counts_as_step` adds it
    to the updates attempted (`step`), which an algorithm with several steps per update (TD3's
    delayed actor) counts once."""
    skipped = (~finite).astype(jnp.int32)
    return counters.replace(
        step=counters.step + 1 if counts_as_step else counters.step,
        nonfinite_updates=counters.nonfinite_updates + skipped,
        consecutive_nonfinite=jnp.where(finite, 0, counters.consecutive_nonfinite + 1),
    )
