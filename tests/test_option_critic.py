"""Option-critic (`algo=option_critic`): its returns and losses against hand-computed values, its
option choice, learning on the chain probe env, and a run through `soc_jax.train` that resumes
exactly."""

from __future__ import annotations

import dataclasses
import json

import helpers
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from soc_jax import config, config_format, evaluate, train
from soc_jax.algos.on_policy.losses import option_bootstrap
from soc_jax.algos.option_critic import acting, losses

GAMMA = 0.5


def _returns(reward, terminal, end, bootstrap):
    column = lambda x: jnp.asarray(x, jnp.float32)[:, None]  # noqa: E731  [T] -> [T, N=1]
    g = losses.n_step_option_returns(
        column(reward), column(terminal), column(end), column(bootstrap), GAMMA
    )
    return np.asarray(g[:, 0])


def test_n_step_returns_bootstrap_only_at_the_rollout_end_while_the_episode_goes_on():
    # G2 = 3 + 0.5 * 10 = 8, G1 = 2 + 0.5 * 8 = 6, G0 = 1 + 0.5 * 6 = 4; the inner bootstraps
    # (99) are never read.
    g = _returns([1, 2, 3], [0, 0, 0], [0, 0, 0], [99, 99, 10])
    np.testing.assert_allclose(g, [4.0, 6.0, 8.0])


def test_n_step_returns_stop_at_a_terminal_and_bootstrap_at_a_truncation():
    # Terminal at t = 1: G1 = 2, G0 = 1 + 0.5 * 2 = 2; a new episode from t = 2: G2 = 3 + 5.
    np.testing.assert_allclose(_returns([1, 2, 3], [0, 1, 0], [0, 1, 0], [99, 99, 10]), [2, 2, 8])
    # Truncated at t = 1 with U(s'_1, w_1) = 4: G1 = 2 + 0.5 * 4 = 4, G0 = 1 + 0.5 * 4 = 3.
    np.testing.assert_allclose(_returns([1, 2, 3], [0, 0, 0], [0, 1, 0], [99, 4, 10]), [3, 4, 8])


@pytest.mark.parametrize("beta, expected", [(0.0, 1.0), (1.0, 3.0), (0.25, 0.75 * 1 + 0.25 * 3)])
def test_bootstrap_continues_the_option_or_takes_the_best_one(beta, expected):
    q_next = jnp.array([[1.0, 3.0, 2.0]])
    beta_next = jnp.array([[beta, 0.9, 0.9]])
    u = option_bootstrap(q_next, beta_next, jnp.array([0]))
    np.testing.assert_allclose(np.asarray(u), [expected], rtol=1e-6)


def test_termination_gradient_lowers_beta_of_a_good_option_and_raises_it_of_a_bad_one():
    q = jnp.array([[2.0, 0.0], [2.0, 0.0], [2.0, 0.0]])
    epsilon, xi = 0.1, 0.01
    # V = 0.9 * 2 + 0.1 * 1 = 1.9: option 0 has advantage 0.11, option 1 has -1.89.
    np.testing.assert_allclose(
        np.asarray(losses.termination_advantage(q[:2], jnp.array([0, 1]), epsilon, xi)),
        [0.11, -1.89],
        rtol=1e-5,
    )
    prev_option = jnp.array([0, 1, 1])
    start = jnp.array([0.0, 0.0, 1.0])  # the third row starts an episode: no termination there

    def loss(beta):
        b, a, k = 3, 1, 2
        out = losses.option_critic_losses(
            q, beta, jnp.zeros((b, k, a)), jnp.zeros((b, k, a)), jnp.zeros((b, a)),
            jnp.zeros(b, jnp.int32), prev_option, start, jnp.zeros(b), epsilon, xi, 0.0,
        )  # fmt: skip
        return out["termination_loss"]

    grad = np.asarray(jax.grad(loss)(jnp.full((3, 2), 0.5)))
    # d loss / d beta_w(s) = advantage / B at the previous option; descent moves beta against it.
    np.testing.assert_allclose(grad, [[0.11 / 3, 0], [0, -1.89 / 3], [0, 0]], rtol=1e-5)


def test_epsilon_greedy_choice_frequencies():
    n, epsilon = 40_000, 0.2
    q = jnp.tile(jnp.array([[0.0, 1.0, -1.0, 0.5]]), (n, 1))
    chosen = np.asarray(acting.epsilon_greedy(jax.random.key(0), q, epsilon))
    freq = np.bincount(chosen, minlength=4) / n
    expected = np.array([0.05, 0.85, 0.05, 0.05])  # eps / K each, plus 1 - eps on the argmax
    np.testing.assert_allclose(freq, expected, atol=4 * np.sqrt(0.05 * 0.95 / n) + 1e-3)
    greedy = np.asarray(acting.epsilon_greedy(jax.random.key(1), q[:100], 0.0))
    assert (greedy == 1).all()


def test_config_sections_refuse_foreign_keys_and_round_trip():
    with pytest.raises(
        config.ConfigError, match=r"^batch_size is a key of algo=soc[|a-z_]*, not of"
    ):
        config.parse_overrides(["algo=option_critic", "batch_size=8"])
    with pytest.raises(
        config.ConfigError, match=r"^xi is a key of algo=option_critic\|ppoc, not of"
    ):
        config.parse_overrides(["xi=0.1"])
    with pytest.raises(config.ConfigError, match=r"^epsilon=1.5: expected a value in \[0.0, 1.0"):
        config.parse_overrides(["algo=option_critic", "epsilon=1.5"])
    with pytest.raises(config.ConfigError, match=r"^chunk_steps=2000: expected a multiple of"):
        config.parse_overrides(["algo=option_critic", "rollout_length=7"])
    cfg, _ = config.parse_overrides(["algo=option_critic", "env=chain", "xi=0.05"])
    saved = json.loads(json.dumps(config_format.to_dict(cfg)))
    assert "batch_size" not in saved  # SOC's keys, which option-critic never reads
    assert config_format.from_dict(saved) == cfg and cfg.algo_section.xi == 0.05
    soc = config.Config()
    # SOC's keys are saved as its section too (format 3), not flat among the shared ones.
    assert config_format.to_dict(soc)[config.SECTION_FIELD] == dataclasses.asdict(soc.algo_section)
    assert config_format.from_dict(config_format.to_dict(soc)) == soc


# --- Learning and the host loop. ---

CHAIN = ["algo=option_critic", "env=chain", "hidden_size=16", "eval_episodes=4"]


@pytest.fixture(scope="module")
def chain_run():
    cfg, chunks, figures = helpers.train_and_evaluate(
        [*CHAIN, "total_steps=8000", "chunk_steps=2000"]
    )
    return cfg, chunks[-1], figures


def test_learns_the_chain(chain_run):
    cfg, _, figures = chain_run
    # Optimal: always right, L - 1 = 4 steps to the paying end (envs/probe.py).
    np.testing.assert_allclose(figures["eval/episode_return"], 1.0)
    np.testing.assert_allclose(figures["eval/episode_length"], 4.0)
    usage = figures["eval/option_usage"]
    np.testing.assert_allclose(usage.sum(axis=-1), 1.0, rtol=1e-6)
    assert usage.shape == (cfg.num_seeds, cfg.num_options)


def test_chunk_counts_env_steps_and_updates(chain_run):
    cfg, metrics, _ = chain_run
    assert int(metrics["counters/env_steps"][0]) == cfg.total_steps
    per_update = cfg.algo_section.rollout_length * cfg.num_envs
    assert float(metrics["count/updates"][0]) == cfg.chunk_steps // per_update
    assert int(metrics["counters/nonfinite_updates"][0]) == 0


BANDIT = [
    "algo=option_critic",
    "env=bandit",
    "hidden_size=8",
    "num_seeds=2",
]


# (a 600-step run, the same run stopped at 400 and resumed to 600)
bandit_runs = helpers.straight_and_resumed_fixture("option_critic", BANDIT)


def test_train_runs_checkpoints_and_resumes_exactly(bandit_runs):
    saved = helpers.resumed_like_straight(
        *bandit_runs, {"eval/option_duration", "eval/option_usage", "eval/beta_mean"}
    )
    assert saved["algo"] == "option_critic" and saved["algo_section"]["hidden_size"] == 8


def test_resume_names_the_saved_algorithm_s_keys(bandit_runs, capsys):
    _, split = bandit_runs
    assert train.main([f"resume={split}", "xi=0.5"]) == train.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "only total_steps, compile_cache, wandb, max_nonfinite, devices" in err
    assert "process_id and the learning rates may change, got xi=0.5" in err


def test_evaluate_restores_and_reports_options(bandit_runs, tmp_path, capsys):
    straight, _ = bandit_runs
    assert evaluate.main([f"run_dir={straight}", "episodes=3", f"out={tmp_path}"]) == 0
    result = json.loads((tmp_path / evaluate.TRACE_FILE).read_text())
    assert result["checkpoint_step"] == 600 and len(result["seeds"]) == 2
    quality = result["seeds"][0]["option_quality"]
    assert quality["option_duration"] == 1.0  # one-step episodes: one option each
    assert len(result["seeds"][0]["episodes"]) == 3
    assert "duration 1.0 steps" in capsys.readouterr().out
