"""What the evaluation says about options (option_quality.py, evaluation_trace.summarize_trace), the
silhouette and distinctness measures, and the evaluation's determinism and key hygiene."""

import dataclasses
import functools

import helpers
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tolerances

from soc_jax import algorithm, evaluation_trace
from soc_jax import config as config_lib
from soc_jax.algos.soc import algorithm as soc_algorithm
from soc_jax.algos.soc import clustering, rollout, targets
from soc_jax.networks import gaussian_sym_kl
from soc_jax.option_quality import evaluation_metrics

K = 3


def _hand_made_trace():
    """Two envs, six steps. Env 0 runs 0, 0, 0, 1, 1, 1 with beta > 0.5 at steps 1 and 2 (the
    first re-draws option 0); env 1 runs option 2 for four steps, then its episode is over (the
    option it shows afterwards must not count)."""
    option = jnp.array([[0, 2], [0, 2], [0, 2], [1, 2], [1, 0], [1, 0]])
    alive = jnp.array([[1, 1]] * 4 + [[1, 0]] * 2, bool)
    option_end = jnp.zeros((6, 2), bool).at[1, 0].set(True).at[2, 0].set(True)
    cluster = jnp.array([[0, -1], [0, -1], [1, 2], [1, 2], [1, 2], [2, 2]])
    return {
        "option": option,
        "alive": alive,
        "option_end": option_end,
        "beta": jnp.zeros((6, 2)),
        "reward": jnp.ones((6, 2)),
        "distinctness": jnp.arange(12.0).reshape(6, 2),
        "cluster": cluster,
    }


def test_evaluation_metrics_of_a_hand_made_trace():
    summary = evaluation_trace.summarize_trace(_hand_made_trace(), K)
    ev = evaluation_metrics(jax.tree.map(lambda x: np.asarray(x)[None], summary))  # 1 seed
    # 10 alive steps, 2 episodes, 1 change: 10 / (1 + 2) steps per option. Counting every
    # termination as an end (the old measure): 10 / (2 + 2).
    np.testing.assert_allclose(ev["eval/option_duration"], [10 / 3])
    np.testing.assert_allclose(ev["eval/termination_duration"], [2.5])
    np.testing.assert_allclose(ev["eval/switches_per_1000"], [100.0])
    np.testing.assert_allclose(ev["eval/option_usage"], [[0.3, 0.3, 0.4]])
    np.testing.assert_allclose(ev["eval/option_usage_min"], [0.3])
    # Runs: env 0's option 0 (steps 0-2) and option 1 (3-5); env 1's option 2 (0-3). Env 1's
    # switch to option 0 at step 4 is after its episode ended and starts no run.
    np.testing.assert_allclose(ev["eval/option_run_share"], [[1 / 3, 1 / 3, 1 / 3]])
    np.testing.assert_allclose(ev["eval/option_run_length"], [[3.0, 3.0, 4.0]])
    # Distinctness: mean over the alive steps, env 0's 0, 2, .., 10 and env 1's 1, 3, 5, 7.
    np.testing.assert_allclose(ev["eval/distinctness"], [(30 + 16) / 10])
    # Agreement: of the alive steps with a cluster (env 0's six, env 1's two), the executed
    # option is its cluster at env 0 steps 0, 1, 3, 4 and env 1 steps 2, 3: 6 of 8.
    np.testing.assert_allclose(ev["eval/cluster_agreement"], [6 / 8])
    np.testing.assert_allclose(ev["eval/episode_length"], [5.0])


def test_a_rare_option_chosen_as_often_as_another_but_ended_sooner():
    """One env runs 0, 0, 0, 0, 0, 1, 0, 1: options 0 and 1 each start two runs, but option 0's
    last 3 steps on average and option 1's 1, so usage is 3 to 1; option 2 never runs."""
    trace = {
        "option": jnp.array([0, 0, 0, 0, 0, 1, 0, 1])[:, None],
        "alive": jnp.ones((8, 1), bool),
        "option_end": jnp.zeros((8, 1), bool),
        "beta": jnp.zeros((8, 1)),
        "reward": jnp.zeros((8, 1)),
        "distinctness": jnp.zeros((8, 1)),
    }
    summary = evaluation_trace.summarize_trace(trace, K)
    ev = evaluation_metrics(jax.tree.map(lambda x: np.asarray(x)[None], summary))
    np.testing.assert_allclose(ev["eval/option_usage"], [[0.75, 0.25, 0.0]])
    np.testing.assert_allclose(ev["eval/option_run_share"], [[0.5, 0.5, 0.0]])
    np.testing.assert_allclose(ev["eval/option_run_length"][:, :2], [[3.0, 1.0]])
    assert np.isnan(ev["eval/option_run_length"][0, 2])


def test_silhouette_hand_computed():
    # Clusters {0, 1} and {4, 6} on a line; the point at 100 is not valid and must not count.
    z = jnp.array([[0.0], [1.0], [4.0], [6.0], [100.0]])
    labels = jnp.array([0, 0, 1, 1, 1])
    valid = jnp.array([True, True, True, True, False])
    # s(0) = (5 - 1) / 5; s(1) = (4 - 1) / 4; s(4) = (3.5 - 2) / 3.5; s(6) = (5.5 - 2) / 5.5.
    expected = np.mean([0.8, 0.75, 1.5 / 3.5, 3.5 / 5.5])
    np.testing.assert_allclose(clustering.silhouette(z, labels, valid, 3), expected, rtol=1e-5)


def test_silhouette_of_one_cluster_is_undefined_and_a_singleton_scores_zero():
    z = jnp.array([[0.0], [1.0], [5.0]])
    assert np.isnan(clustering.silhouette(z, jnp.zeros(3, jnp.int32), jnp.ones(3, bool), 2))
    # {0, 1} and the singleton {5}: s(0) = (5 - 1) / 5, s(1) = (4 - 1) / 4, s(5) = 0.
    got = clustering.silhouette(z, jnp.array([0, 0, 1]), jnp.ones(3, bool), 2)
    np.testing.assert_allclose(got, (0.8 + 0.75 + 0.0) / 3, rtol=1e-5)


def test_pairwise_distinctness_is_the_mean_pairwise_symmetric_kl():
    key = jax.random.key(0)
    mu = jax.random.normal(key, (5, K, 2))
    log_std = 0.3 * jax.random.normal(jax.random.fold_in(key, 1), (5, K, 2))
    pair = lambda i, j: gaussian_sym_kl(mu[:, i], log_std[:, i], mu[:, j], log_std[:, j])  # noqa: E731
    expected = (pair(0, 1) + pair(0, 2) + pair(1, 2)) / 3
    np.testing.assert_allclose(
        evaluation_trace.pairwise_distinctness(mu, log_std), expected, rtol=1e-5
    )
    same = jnp.broadcast_to(mu[:, :1], mu.shape)
    np.testing.assert_allclose(
        evaluation_trace.pairwise_distinctness(same, jnp.zeros_like(mu)), jnp.zeros(5), atol=1e-6
    )


@pytest.fixture(scope="module")
def setup():
    return helpers.bandit_setup(helpers.tiny_config())


def test_greedy_evaluation_values_are_the_mean_actions_q(setup):
    state = setup.init(jax.random.key(0))
    obs = jnp.array([[1.0], [0.5]])
    mu, _ = setup.agent.policy.apply(state.params.policy, obs)  # [2, K, A]
    got = targets.mean_action_values(setup.agent, state.params, obs, mu)
    for w in range(setup.cfg.num_options):
        q = setup.agent.critic.apply(state.params.critic, obs, jnp.tanh(mu[:, w]))  # [2, N, K]
        # Another program over the same critic: a value sums obs + action, then two hidden
        # layers' fan-ins.
        terms = 2 + 2 * setup.cfg.algo_section.hidden_size
        np.testing.assert_allclose(
            got[:, w], jnp.min(q[:, :, w], axis=0), **tolerances.float32(terms, q)
        )


def test_terminal_states_join_the_running_statistics(setup):
    state = setup.init(jax.random.key(0))
    step = jax.jit(
        functools.partial(rollout.env_step, agent=setup.agent, env=setup.env, cfg=setup.cfg)
    )
    new, transition, _ = step(state, jax.random.key(1), np.bool_(True))
    # Every bandit step ends its episode: each env adds its s and its terminal s'.
    assert float(new.stats.count) == 2 * setup.cfg.num_envs
    rows = jnp.concatenate([transition.obs, transition.next_obs])
    np.testing.assert_allclose(new.stats.mean[:1], jnp.mean(rows, axis=0), rtol=1e-6)


def test_training_chunk_and_evaluation_pass_the_key_reuse_checker():
    # One seed, which runs unbatched (algorithm.over_seeds): under vmap, jax 0.9.2's checker
    # reports any lax.scan over split keys as a reuse, even
    # jax.vmap(lambda k: lax.scan(lambda c, x: (c, jax.random.normal(x)), 0, split(k, 3))).
    cfg = config_lib.replace(helpers.tiny_config(), num_seeds=1, termination_option="uniform")
    env = helpers.bandit_setup(helpers.tiny_config()).env
    # The checker reads each jitted program's jaxpr as it is traced, every branch of the warm-up,
    # the assigner's start and its windows included: tracing is the check, nothing need run.
    with jax.debug_key_reuse(True):
        algo = soc_algorithm.make_soc(cfg, env, env)
        keys = algorithm.seed_keys(cfg)
        state = jax.eval_shape(algo.init, keys)
        traced = [algo.train_chunk.trace(state, jnp.int32(0)), algo.evaluate.trace(state, keys)]
        # Not vacuous: the same checker refuses a program that draws twice from one key.
        reuse = jax.jit(lambda k: jax.random.normal(k) + jax.random.uniform(k))
        with pytest.raises(jax.errors.KeyReuseError):
            reuse.trace(keys[0])
    assert all(t.jaxpr.eqns for t in traced)


def test_evaluation_is_deterministic_given_the_state(setup):
    cfg = dataclasses.replace(setup.cfg, num_seeds=1)
    algo = soc_algorithm.make_soc(cfg, setup.env, setup.env)
    state = algo.init(algorithm.seed_keys(cfg))
    first = algo.evaluate(state, jnp.stack([jax.random.key(1)]))
    second = algo.evaluate(state, jnp.stack([jax.random.key(2)]))
    # The bandit's reset and reward do not depend on the key, and nothing else may.
    np.testing.assert_array_equal(first["option_usage"], second["option_usage"])
    np.testing.assert_array_equal(first["episode_return"], second["episode_return"])


def test_per_option_metrics_and_the_config_reach_tensorboard(tmp_path):
    from soc_jax.metrics import TB_DIR, RunLogger

    logger = RunLogger(tmp_path)
    usage = np.array([[0.25, 0.75], [1.0, 0.0]])  # [S = 2, K = 2]
    logger.write(7, {"eval/option_usage": usage, "eval/option_usage_min": usage.min(axis=1)})
    logger.write_config({"env": "hopper", "num_options": 4})
    logger.close()
    assert helpers.tensorboard_values(tmp_path / TB_DIR) == {
        "eval/option_usage/option0/seed0": (7, 0.25),
        "eval/option_usage/option1/seed0": (7, 0.75),
        "eval/option_usage/option0/seed1": (7, 1.0),
        "eval/option_usage/option1/seed1": (7, 0.0),
        "eval/option_usage_min/seed0": (7, 0.25),
        "eval/option_usage_min/seed1": (7, 0.0),
        "config/text_summary": (
            0,
            "| key | value |\n| --- | --- |\n| env | 'hopper' |\n| num_options | 4 |",
        ),
    }


@pytest.fixture(scope="module")
def chain_traces():
    """Evaluation traces of an untrained K = 3 agent on the chain (20-step episodes, 256 in
    parallel), by `eval_termination` and key."""
    from soc_jax import config

    out = {}
    for mode in ("sample", "threshold"):
        cfg, _ = config.parse_overrides(
            # The paper's set: pi_Omega is softmax(Q_Omega of the mean actions) at T = 1.
            ["env=chain", "option_defaults=paper", "num_options=3", "num_seeds=1"]
            + [f"eval_termination={mode}"]
        )
        algo = algorithm.make_from_config(cfg, eval_episodes=256)
        state = algo.init(algorithm.seed_keys(cfg))
        for key in (1, 2):
            trace = algo.trace(state, jnp.stack([jax.random.key(key)]), -1)
            out[mode, key] = jax.tree.map(lambda x: np.asarray(x[0]), trace)
        out[mode, "setup"] = (cfg, algo, jax.tree.map(lambda x: x[0], state))
    return out


def _going_on(trace):
    """Steps whose episode goes on after them: only there can an option end."""
    alive = trace["alive"]
    return alive[:-1] & alive[1:]


def test_sampled_evaluation_terminations_end_options_at_rate_beta(chain_traces):
    trace = chain_traces["sample", 1]
    mask = _going_on(trace)
    ended = trace["option_end"][:-1][mask].astype(np.float64)
    beta = trace["beta"][:-1][mask].astype(np.float64)
    assert 0.05 < beta.mean() < 0.95 and not np.all((beta > 0.5) == ended)
    standard_error = np.sqrt(np.sum(beta * (1 - beta))) / beta.size
    assert abs(ended.mean() - beta.mean()) < 4 * standard_error
    # The draws come from the evaluation's key: another key, other terminations.
    other = chain_traces["sample", 2]
    assert not np.array_equal(other["option_end"], trace["option_end"])


def test_threshold_evaluation_terminations_are_beta_above_one_half(chain_traces):
    trace = chain_traces["threshold", 1]
    mask = _going_on(trace)
    np.testing.assert_array_equal(trace["option_end"][:-1][mask], trace["beta"][:-1][mask] > 0.5)
    np.testing.assert_array_equal(chain_traces["threshold", 2]["option"], trace["option"])


def test_the_trace_records_the_entropy_of_pi_omega_at_each_visited_state(chain_traces):
    from soc_jax.algos.soc import rollout as rollout_lib

    cfg, algo, state = chain_traces["sample", "setup"]
    trace = chain_traces["sample", 1]
    obs = jnp.asarray(trace["obs"][:3].reshape(-1, trace["obs"].shape[-1]))
    x = rollout_lib._inputs(state.stats, obs, cfg)
    mu, _ = algo.agent.policy.apply(state.params.policy, x)
    pi = jax.nn.softmax(targets.mean_action_values(algo.agent, state.params, x, mu) / 1.0, -1)
    expected = -np.sum(np.asarray(pi) * np.log(np.asarray(pi)), axis=-1)
    np.testing.assert_allclose(trace["option_entropy"][:3].reshape(-1), expected, rtol=1e-4)
    summary = jax.tree.map(
        lambda x: np.asarray(x)[None], evaluation_trace.summarize_trace(trace, K)
    )
    alive = trace["alive"]
    entropies = trace["option_entropy"][alive]
    np.testing.assert_allclose(
        evaluation_metrics(summary)["eval/option_policy_entropy"],
        [entropies.mean()],
        **tolerances.float32(entropies.size, entropies),  # a mean over the alive steps
    )
