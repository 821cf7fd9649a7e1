"""PPOC (`algo=ppoc`): PPO's clipping, GAE and the termination gradient against hand-computed
values, learning on the chain probe env, and a run through `soc_jax.train` that resumes exactly."""

from __future__ import annotations

import json

import helpers
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tolerances

from soc_jax import config, config_format, train
from soc_jax.algos.option_critic import losses as option_critic_losses
from soc_jax.algos.ppoc import losses

CLIP = 0.2


# (ratio, advantage, objective min(r A, clip(r) A), whether the gradient reaches the ratio)
CLIP_CASES = [
    (1.1, 2.0, 2.2, True),  # inside the range: plain r A, either sign
    (1.1, -2.0, -2.2, True),
    (1.5, 2.0, 2.4, False),  # above, A > 0: capped at 1.2 A, no push further up
    (1.5, -2.0, -3.0, True),  # above, A < 0: the unclipped, worse value keeps pulling it down
    (0.5, 2.0, 1.0, True),  # below, A > 0: the unclipped, worse value keeps pulling it up
    (0.5, -2.0, -1.6, False),  # below, A < 0: floored at 0.8 A, no push further down
]


@pytest.mark.parametrize("ratio, advantage, objective, flows", CLIP_CASES)
def test_clipped_surrogate_by_hand(ratio, advantage, objective, flows):
    def loss(log_ratio):
        value, _ = losses.clipped_surrogate(log_ratio, jnp.array([advantage]), CLIP)
        return value

    log_ratio = jnp.log(jnp.array([ratio]))
    np.testing.assert_allclose(float(loss(log_ratio)), -objective, rtol=1e-5)
    # d(-r A)/d log r = -r A where unclipped, 0 where the clip holds it.
    grad = float(jax.grad(loss)(log_ratio)[0])
    np.testing.assert_allclose(grad, -ratio * advantage if flows else 0.0, rtol=1e-5, atol=1e-7)


def test_clipped_surrogate_counts_only_weighted_rows():
    log_ratio = jnp.log(jnp.array([1.1, 1.5, 0.5, 3.0]))
    advantage = jnp.array([2.0, 2.0, 2.0, 100.0])
    weight = jnp.array([1.0, 1.0, 1.0, 0.0])  # the last row chose no option: it is no sample
    value, fraction = losses.clipped_surrogate(log_ratio, advantage, CLIP, weight)
    np.testing.assert_allclose(float(value), -(2.2 + 2.4 + 1.0) / 3, rtol=1e-5)
    np.testing.assert_allclose(float(fraction), 2 / 3, rtol=1e-6)


GAMMA, LAM = 0.5, 0.5
VALUE = [0.5, 1.0, 2.0]  # Q_Omega(s_t, w_t)


def _gae(terminal, end, bootstrap, lam=LAM, value=VALUE, reward=(1.0, 2.0, 3.0)):
    column = lambda x: jnp.asarray(x, jnp.float32)[:, None]  # noqa: E731  [T] -> [T, N=1]
    adv, ret = losses.gae(
        column(reward), column(terminal), column(end), column(value), column(bootstrap), GAMMA, lam
    )
    return np.asarray(adv[:, 0]), np.asarray(ret[:, 0])


def test_gae_inside_an_episode_reads_the_next_value_and_the_last_bootstrap():
    # delta_2 = 3 + 0.5 * 4 - 2 = 3, delta_1 = 2 + 0.5 * 2 - 1 = 2, delta_0 = 1 + 0.5 * 1 - 0.5 = 1;
    # A_2 = 3, A_1 = 2 + 0.25 * 3 = 2.75, A_0 = 1 + 0.25 * 2.75 = 1.6875. Inner bootstraps unread.
    adv, ret = _gae([0, 0, 0], [0, 0, 0], [99, 99, 4])
    np.testing.assert_allclose(adv, [1.6875, 2.75, 3.0])
    np.testing.assert_allclose(ret, [2.1875, 3.75, 5.0])


def test_gae_stops_at_a_terminal_and_bootstraps_at_a_truncation():
    # Terminal at t = 1: delta_1 = 2 - 1 = 1 (no future), and A_1 does not reach into t = 2.
    adv, _ = _gae([0, 1, 0], [0, 1, 0], [99, 99, 4])
    np.testing.assert_allclose(adv, [1.25, 1.0, 3.0])
    # Time limit at t = 1 with U(s'_1, w_1) = 6: delta_1 = 2 + 0.5 * 6 - 1 = 4, A_0 = 1 + 0.25 * 4.
    adv, _ = _gae([0, 0, 0], [0, 1, 0], [99, 6, 4])
    np.testing.assert_allclose(adv, [2.0, 4.0, 3.0])


def test_gae_at_lambda_one_gives_option_critic_s_n_step_returns():
    key = jax.random.key(3)
    k_r, k_v, k_b = jax.random.split(key, 3)
    t, n = 6, 3
    reward = jax.random.normal(k_r, (t, n))
    value = jax.random.normal(k_v, (t, n))
    bootstrap = jax.random.normal(k_b, (t, n))
    terminal = jnp.zeros((t, n)).at[2, 0].set(1.0)
    end = terminal.at[4, 1].set(1.0)
    _, ret = losses.gae(reward, terminal, end, value, bootstrap, GAMMA, 1.0)
    expected = option_critic_losses.n_step_option_returns(reward, terminal, end, bootstrap, GAMMA)
    # Two recursions over t = 6 steps, each adding a reward and a discounted value of size ~1.
    scale = jnp.concatenate([reward, value, bootstrap])
    np.testing.assert_allclose(
        np.asarray(ret), np.asarray(expected), **tolerances.float32(2 * t, scale)
    )


def _minibatch(rows: int, **fields) -> losses.Minibatch:
    defaults = dict(
        x=jnp.zeros((rows, 1)),
        pre_tanh=jnp.zeros((rows, 1)),
        option=jnp.zeros(rows, jnp.int32),
        prev_option=jnp.zeros(rows, jnp.int32),
        episode_start=jnp.zeros(rows),
        new_option=jnp.zeros(rows),
        old_log_prob=jnp.zeros(rows),
        old_option_log_prob=jnp.zeros(rows),
        advantage=jnp.zeros(rows),
        option_advantage=jnp.zeros(rows),
        returns=jnp.zeros(rows),
    )
    return losses.Minibatch(**{**defaults, **fields})


def test_termination_gradient_lowers_beta_of_a_good_option_and_raises_it_of_a_bad_one():
    q = jnp.tile(jnp.array([[2.0, 0.0]]), (3, 1))
    logits = jnp.tile(jnp.log(jnp.array([[3.0, 1.0]])), (3, 1))  # pi_Omega = (0.75, 0.25)
    xi = 0.01
    # V_Omega = 0.75 * 2 = 1.5: option 0 has advantage 0.51, option 1 has -1.49.
    np.testing.assert_allclose(
        np.asarray(losses.termination_advantage(q[:2], logits[:2], jnp.array([0, 1]), xi)),
        [0.51, -1.49],
        rtol=1e-5,
    )
    # The third row starts an episode: no option was active, so no termination was sampled.
    batch = _minibatch(
        3, prev_option=jnp.array([0, 1, 1]), episode_start=jnp.array([0.0, 0.0, 1.0])
    )
    zeros = jnp.zeros((3, 2, 1))

    def loss(beta):
        out = losses.ppoc_losses(q, beta, logits, zeros, zeros, batch, CLIP, xi)
        return out["termination_loss"]

    grad = np.asarray(jax.grad(loss)(jnp.full((3, 2), 0.5)))
    # d loss / d beta_w(s) = advantage / B at the previous option; descent moves beta against it.
    np.testing.assert_allclose(grad, [[0.51 / 3, 0], [0, -1.49 / 3], [0, 0]], rtol=1e-5)


def test_policy_over_options_learns_only_where_it_chose():
    batch = _minibatch(
        2,
        option=jnp.array([1, 1]),
        new_option=jnp.array([1.0, 0.0]),  # the second row's option went on: pi_Omega did not act
        option_advantage=jnp.array([1.0, 1.0]),
        old_option_log_prob=jnp.log(jnp.array([0.5, 0.5])),
    )
    zeros = jnp.zeros((2, 2, 1))

    def loss(logits):
        out = losses.ppoc_losses(
            zeros[..., 0], zeros[..., 0], logits, zeros, zeros, batch, CLIP, 0.0
        )
        return out["option_policy_loss"]

    grad = np.asarray(jax.grad(loss)(jnp.zeros((2, 2))))
    # Row 0: -d(pi_1 / 0.5)/d logits = -(pi_1 (e_1 - pi)) / 0.5 = (0.5, -0.5); row 1: nothing.
    np.testing.assert_allclose(grad, [[0.5, -0.5], [0.0, 0.0]], rtol=1e-5)


def test_config_keys_and_one_line_errors():
    cfg, _ = config.parse_overrides(["algo=ppoc", "env=chain", "rollout_length=25", "clip=0.1"])
    assert cfg.algo_section.clip == 0.1 and cfg.algo_section.num_epochs == 10
    saved = json.loads(json.dumps(config_format.to_dict(cfg)))
    assert config_format.from_dict(saved) == cfg
    with pytest.raises(config.ConfigError, match=r"^num_minibatches=3: expected a divisor of "):
        config.parse_overrides(["algo=ppoc", "env=chain", "rollout_length=25", "num_minibatches=3"])
    with pytest.raises(config.ConfigError, match=r"^epsilon is a key of algo=option_critic, not"):
        config.parse_overrides(["algo=ppoc", "epsilon=0.1"])
    with pytest.raises(config.ConfigError, match=r"^gae_lambda=1.5: expected a value in \[0.0"):
        config.parse_overrides(["algo=ppoc", "gae_lambda=1.5"])


def test_help_lists_ppoc_s_keys(capsys):
    assert train.main(["algo=ppoc", "--help"]) == 0
    text = capsys.readouterr().out
    assert "keys of algo=ppoc" in text
    for key in ("clip", "gae_lambda", "num_epochs", "num_minibatches", "option_entropy_weight"):
        assert f"\n  {key} " in text
    assert "batch_size" not in text and "epsilon" not in text


# --- Learning and the host loop. ---

CHAIN = [
    "algo=ppoc",
    "env=chain",
    "hidden_size=16",
    "eval_episodes=4",
    "rollout_length=25",
    "num_minibatches=4",
    "total_steps=8000",
    "chunk_steps=400",
]


@pytest.fixture(scope="module")
def chain_run():
    return helpers.train_and_evaluate(CHAIN)


def test_learns_the_chain(chain_run):
    cfg, chunks, figures = chain_run
    # Optimal: always right, L - 1 = 4 steps to the paying end (envs/probe.py), 1/4 a step.
    np.testing.assert_allclose(figures["eval/episode_return"], 1.0)
    np.testing.assert_allclose(figures["eval/episode_length"], 4.0)
    first, last = chunks[0]["train/reward_per_step"][0], chunks[-1]["train/reward_per_step"][0]
    assert first < 0.15 and last > 0.24  # the sampled policy too, from a random start
    usage = figures["eval/option_usage"]
    np.testing.assert_allclose(usage.sum(axis=-1), 1.0, rtol=1e-6)
    assert usage.shape == (cfg.num_seeds, cfg.num_options)


def test_chunk_counts_env_steps_and_minibatch_steps(chain_run):
    cfg, chunks, _ = chain_run
    section = cfg.algo_section
    assert int(chunks[-1]["counters/env_steps"][0]) == cfg.total_steps
    per_update = section.rollout_length * cfg.num_envs
    assert float(chunks[-1]["count/updates"][0]) == cfg.chunk_steps // per_update
    assert int(chunks[-1]["counters/nonfinite_updates"][0]) == 0
    # Each ratio starts at 1 and moves by at most what a few clipped steps allow.
    assert 0.0 < chunks[-1]["loss/clip_fraction"][0] < 0.5


BANDIT = [
    "algo=ppoc",
    "env=bandit",
    "hidden_size=8",
    "num_seeds=2",
    "rollout_length=10",
    "num_minibatches=4",
    "num_epochs=2",
]


# (a 600-step run, the same run stopped at 400 and resumed to 600)
bandit_runs = helpers.straight_and_resumed_fixture("ppoc", BANDIT)


def test_train_runs_checkpoints_and_resumes_exactly(bandit_runs):
    straight, split = bandit_runs
    saved = helpers.resumed_like_straight(
        straight, split, {"eval/option_duration", "eval/option_usage", "eval/beta_mean"}
    )
    assert saved["algo"] == "ppoc" and saved["algo_section"]["num_epochs"] == 2
    (state, _, step), (resumed, _, _) = helpers.restore_run(straight), helpers.restore_run(split)
    assert step == 600 and state.target is None
    # Params, optimiser, env states, keys, counters: the same bits.
    for a, b in zip(helpers.state_arrays(state), helpers.state_arrays(resumed), strict=True):
        np.testing.assert_array_equal(a, b)
