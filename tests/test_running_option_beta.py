"""experiments/running_option_beta.py: visited states split by pi_Omega's preference, by hand."""

import math

import experiment_scripts
import numpy as np

running_option_beta = experiment_scripts.load("running_option_beta")

Q = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0], [0.0, 1.0]])
OPTION = np.array([0, 0, 0, 1])  # step 2 runs option 0 where option 1 leads
BETA = np.array([[0.1, 0.9], [0.3, 0.9], [0.8, 0.2], [0.5, 0.4]])


def test_running_option_split_by_preference_hand_computed():
    row = running_option_beta.split_by_preference(OPTION, Q, 1.0, None, BETA)
    assert row["steps"] == 4
    assert row["not_preferred_share"] == 0.25
    assert math.isclose(row["beta_preferred"], (0.1 + 0.3 + 0.4) / 3)
    assert math.isclose(row["beta_not_preferred"], 0.8)
    e = math.e
    # pi_Omega at step 2 = softmax([0, 1]); V = e / (1 + e); option 0's advantage = -V.
    assert math.isclose(row["pi_not_preferred"], 1 / (1 + e))
    assert math.isclose(row["pi_preferred"], e / (1 + e))
    assert math.isclose(row["median_advantage_over_t_not_preferred"], -e / (1 + e))
    # Over every option at every state: the argmax options' betas [0.1, 0.3, 0.2, 0.4] all hold
    # the advantage 1 - e/(1+e), the others' [0.9, 0.9, 0.8, 0.5] the advantage -e/(1+e), so the
    # correlation is the point-biserial (M_argmax - M_others) / std(beta) * sqrt(1/2 * 1/2).
    assert math.isclose(row["beta_argmax"], 0.25)
    assert math.isclose(row["beta_others"], 0.775)
    betas = np.array([0.1, 0.3, 0.2, 0.4, 0.9, 0.9, 0.8, 0.5])
    std = math.sqrt(np.mean(betas**2) - np.mean(betas) ** 2)
    assert math.isclose(row["advantage_beta_correlation"], (0.25 - 0.775) / std * 0.5)
    halved = running_option_beta.split_by_preference(OPTION, Q, 0.5, None, BETA)
    # Logits [0, 2] at step 2: V = e^2 / (1 + e^2), and the advantage is reported in units of T.
    v = math.exp(2) / (1 + math.exp(2))
    assert math.isclose(halved["median_advantage_over_t_not_preferred"], -v / 0.5)


def test_the_usage_bias_is_part_of_the_preference():
    # With b = [2, 0], option 0's logits lead at every state: no step is left unpreferred.
    row = running_option_beta.split_by_preference(
        OPTION[:3], Q[:3], 1.0, np.array([2.0, 0.0]), BETA[:3]
    )
    assert row["not_preferred_share"] == 0.0
    assert row["beta_not_preferred"] is None
    assert row["median_advantage_over_t_not_preferred"] is None
