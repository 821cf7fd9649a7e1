"""experiments/usage_bias_check.py: choice shares by hand, and batch-averaged potentials."""

import math

import experiment_scripts
import jax.numpy as jnp
import numpy as np

from soc_jax.algos.soc import policy_over_options

usage_bias_check = experiment_scripts.load("usage_bias_check")

LOGITS = np.array([[1.0, 0.0], [0.0, 1.0], [2.0, 0.0]])


def test_choice_shares_hand_computed():
    shares = usage_bias_check.choice_shares(LOGITS, np.zeros(2))
    assert shares["argmax"] == [2 / 3, 1 / 3]
    e = math.e
    # softmax of each row: [e, 1] / (e + 1), [1, e] / (e + 1), [e^2, 1] / (e^2 + 1)
    first = (e / (e + 1) + 1 / (e + 1) + e**2 / (e**2 + 1)) / 3
    assert np.allclose(shares["soft"], [first, 1 - first])
    # A bias of -1.5 on option 0 leaves it the argmax only where it leads by 2.
    assert usage_bias_check.choice_shares(LOGITS, np.array([-1.5, 0.0]))["argmax"] == [1 / 3, 2 / 3]


def test_choice_shares_pool_draws():
    # Two draws of the same three states count as six states.
    draws = np.stack([LOGITS, LOGITS[:, ::-1]])
    assert usage_bias_check.choice_shares(draws, np.zeros(2))["argmax"] == [0.5, 0.5]


def test_batched_potentials_average_the_batches():
    a = jnp.array([[3.0, 0.0], [0.0, 0.0]])  # option 0 leads at one state of two
    b = jnp.array([[0.0, 0.0], [0.0, 5.0]])  # option 1 leads at one state of two
    each = [policy_over_options.balancing_potentials(x) for x in (a, b)]
    got = usage_bias_check.batched_potentials(jnp.concatenate([a, b, a[:1]]), batch=2)
    # The partial batch (a's first state alone) is dropped; the rest is the mean of the two.
    assert np.allclose(got, (each[0] + each[1]) / 2, atol=1e-6)
    # Each batch's own potentials balance its soft choice; their mean need not balance either.
    for x, g in zip((a, b), each, strict=True):
        soft = usage_bias_check.choice_shares(np.asarray(x), np.asarray(g))["soft"]
        assert np.allclose(soft, [0.5, 0.5], atol=1e-3)
