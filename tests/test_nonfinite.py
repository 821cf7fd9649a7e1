"""The optimiser step every algorithm skips where a loss or a gradient is not finite."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import optax
import pytest

from soc_jax.algos import nonfinite
from soc_jax.types import Counters

PARAMS = {"w": jnp.array([1.0, -2.0]), "b": jnp.array(0.5)}
GRADS = {"w": jnp.array([0.5, 0.25]), "b": jnp.array(-1.0)}


def _step(loss, grads, opt_state=None):
    tx = optax.adam(0.1)
    opt_state = tx.init(PARAMS) if opt_state is None else opt_state
    return nonfinite.apply_if_finite(tx, jnp.asarray(loss), grads, opt_state, PARAMS), opt_state


def test_a_finite_step_is_the_optimiser_s_own():
    (params, opt_state, finite), _ = _step(1.0, GRADS)
    tx = optax.adam(0.1)
    updates, expected_opt = tx.update(GRADS, tx.init(PARAMS), PARAMS)
    expected = optax.apply_updates(PARAMS, updates)
    assert bool(finite)
    for name in PARAMS:
        np.testing.assert_array_equal(params[name], expected[name])
    assert int(opt_state[0].count) == int(expected_opt[0].count) == 1


@pytest.mark.parametrize(
    "loss, grads",
    [
        (jnp.nan, GRADS),  # a NaN loss whose gradients happen to be finite
        (1.0, {**GRADS, "w": jnp.array([0.5, jnp.inf])}),
        (1.0, {**GRADS, "b": jnp.array(jnp.nan)}),
    ],
)
def test_a_nonfinite_loss_or_gradient_keeps_params_and_optimiser(loss, grads):
    (params, opt_state, finite), before = _step(loss, grads)
    assert not bool(finite)
    for name in PARAMS:
        np.testing.assert_array_equal(params[name], PARAMS[name])
    assert int(opt_state[0].count) == int(before[0].count) == 0
    np.testing.assert_array_equal(opt_state[0].mu["w"], before[0].mu["w"])


def test_skips_are_counted_and_a_finite_update_ends_the_streak():
    c = Counters.zeros()
    for finite in (False, False, True, False):
        c = nonfinite.count_skips(c, jnp.asarray(finite))
    assert (int(c.step), int(c.nonfinite_updates), int(c.consecutive_nonfinite)) == (4, 3, 1)
    c = nonfinite.count_skips(c, jnp.asarray(False), counts_as_step=False)
    assert (int(c.step), int(c.nonfinite_updates), int(c.consecutive_nonfinite)) == (4, 4, 2)


def test_a_step_to_infinite_parameters_from_finite_gradients_is_skipped():
    big = {"w": jnp.array([4.0, 0.25]), "b": jnp.array(-1.0)}
    # At a rate of 1e38, GRADS step to about 1e38 (finite in float32); big's 4.0 to -4e38 (not).
    for grads, rate, stepped in ((GRADS, 0.1, True), (GRADS, 1e38, True), (big, 1e38, False)):
        tx = optax.sgd(rate)
        opt = tx.init(PARAMS)
        params, _, ok = nonfinite.apply_keeping_finite(tx, grads, opt, PARAMS)
        assert bool(ok) is stepped
        moved = optax.apply_updates(PARAMS, tx.update(grads, opt, PARAMS)[0])
        expected = moved if stepped else PARAMS
        for name in PARAMS:
            np.testing.assert_array_equal(params[name], expected[name])
    tx = optax.sgd(0.1)
    nan = {**GRADS, "b": jnp.array(jnp.nan)}
    params, _, ok = nonfinite.apply_keeping_finite(tx, nan, tx.init(PARAMS), PARAMS)
    assert not bool(ok)
    for name in PARAMS:
        np.testing.assert_array_equal(params[name], PARAMS[name])


def test_the_host_loop_stops_on_any_part_s_streak_and_names_the_part():
    from soc_jax import train

    metrics = {
        "counters/consecutive_nonfinite": np.array([0, 2]),
        "counters/consecutive_nonfinite_assigner": np.array([3, 12]),
        "nonfinite/policy": np.array([0.0, 0.0]),
    }
    train._stop_if_not_finite(metrics, 13)  # no seed's streak has reached 13
    with pytest.raises(train.NonFiniteError) as stopped:
        train._stop_if_not_finite(metrics, 12)
    assert str(stopped.value).startswith("12 consecutive assigner steps were not finite (skipped)")
    updates = {**metrics, "nonfinite/policy": np.array([0.0, 2.0])}
    with pytest.raises(
        train.NonFiniteError, match="updates were not finite .failing losses: policy"
    ):
        train._stop_if_not_finite(updates, 2)
