"""AdInfoHRL (`algo=adinfohrl`): its information objective, advantage weights, TD3 target and
losses against hand-computed values, the option schedule, learning on a probe env, and a run
through `soc_jax.train` that resumes exactly."""

from __future__ import annotations

import functools
import json
import math

import helpers
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
import tolerances

import envs
from soc_jax import algorithm, config, config_format
from soc_jax.algos.adinfohrl import acting, losses, update
from soc_jax.algos.adinfohrl import algorithm as adinfohrl_algorithm
from soc_jax.algos.adinfohrl.networks import OptionNetwork

# --- Initialisation. ---


@pytest.mark.parametrize("scale", [0.0, 0.003])
def test_output_init_scale_sets_each_layers_initialisation(scale):
    """0: LeCun-normal kernels; > 0: Glorot-uniform hidden kernels, U(+-scale) output kernels."""
    from soc_jax.algos.adinfohrl.networks import make_nets

    nets = make_nets(2, 11, 3, (400, 300), 1e-3, 1e-3, 1e-3, output_init_scale=scale)
    params = nets.init(jax.random.key(0))
    kernels = {
        "/".join(str(getattr(k, "key", k)) for k in path[:-1]): np.asarray(leaf)
        for path, leaf in jax.tree_util.tree_leaves_with_path(params.actor)
        if getattr(path[-1], "key", None) == "kernel"
    }
    layers = sorted(kernels, key=lambda n: int(n.split("_")[-1]))
    assert len(layers) == 3
    first, output = kernels[layers[0]], kernels[layers[-1]]  # [K, in, out]
    assert first.shape == (2, 11, 400) and output.shape == (2, 300, 3)
    if scale > 0:
        assert np.abs(output).max() <= scale and np.abs(output).max() > 0.9 * scale
        glorot_bound = math.sqrt(6.0 / (11 + 400))
        assert np.abs(first).max() <= glorot_bound and np.std(first) < 0.7 * math.sqrt(1 / 11)
    else:
        assert np.std(first) == pytest.approx(math.sqrt(1 / 11), rel=0.1)  # LeCun: 1 / fan_in
        assert np.std(output) == pytest.approx(math.sqrt(1 / 300), rel=0.1)
    critic_out = [
        np.asarray(leaf)
        for path, leaf in jax.tree_util.tree_leaves_with_path(params.critic)
        if getattr(path[-1], "key", None) == "kernel" and leaf.shape[-1] == 1
    ]
    assert len(critic_out) == 1  # the twin critics' output kernels, stacked [2, 300, 1]
    if scale > 0:
        assert np.abs(critic_out[0]).max() <= scale


# --- The information objective. ---


def _two_clusters(key: jax.Array, n: int = 32) -> jax.Array:
    """n inputs [s, a] in 2-D: half about (-2, 0), half about (2, 0)."""
    centre = jnp.where(jnp.arange(n)[:, None] < n // 2, -2.0, 2.0) * jnp.array([1.0, 0.0])
    return centre + 0.3 * jax.random.normal(key, (n, 2))


def _information(net, params, x, weights):
    return losses.weighted_information(net.apply(params, x), weights)["information"]


@pytest.mark.parametrize("released_sign", [False, True])
def test_a_gradient_step_on_the_option_loss_raises_the_information(released_sign):
    x = _two_clusters(jax.random.key(0))
    net = OptionNetwork(num_options=2, hidden=(8, 8))
    params = net.init(jax.random.key(1), x)
    weights = jnp.full(x.shape[0], 1.0 / x.shape[0])

    def loss(p):
        logits = net.apply(p, x)
        value, _ = losses.option_loss(logits, logits, weights, 1.0, 1.0, 0.0)
        return -value if released_sign else value  # the released code minimised -(ours)

    before = _information(net, params, x, weights)
    stepped = jax.tree.map(lambda p, g: p - 0.05 * g, params, jax.grad(loss)(params))
    after = _information(net, stepped, x, weights)
    if released_sign:
        assert after < before  # the released sign lowers I(o; (s, a))
    else:
        assert after > before
    # A few hundred steps of ours separate the clusters: I near log 2, one option per cluster.
    tx = optax.adam(1e-2)

    def adam_step(_, carry):
        params, opt = carry
        updates, opt = tx.update(jax.grad(loss)(params), opt)
        return optax.apply_updates(params, updates), opt

    params, _ = jax.jit(lambda p: jax.lax.fori_loop(0, 300, adam_step, (p, tx.init(p))))(params)
    info = float(_information(net, params, x, weights))
    if not released_sign:
        assert info > 0.9 * math.log(2)
        assigned = np.asarray(jnp.argmax(net.apply(params, x), axis=-1))
        assert len(set(assigned[:16])) == 1 and len(set(assigned[16:])) == 1
        assert assigned[0] != assigned[-1]


def test_weighted_information_by_hand():
    # Two samples: p1 = (1, 0) confident, p2 = (0.5, 0.5), weights 0.25 and 0.75.
    logits = jnp.array([[30.0, -30.0], [0.0, 0.0]])
    weights = jnp.array([0.25, 0.75])
    info = losses.weighted_information(logits, weights)
    conditional = 0.75 * math.log(2)
    marginal_p = np.array([0.25 + 0.375, 0.375])
    marginal = -np.sum(marginal_p * np.log(marginal_p))
    np.testing.assert_allclose(float(info["conditional_entropy"]), conditional, rtol=1e-5)
    np.testing.assert_allclose(float(info["marginal_entropy"]), marginal, rtol=1e-5)
    np.testing.assert_allclose(float(info["information"]), marginal - conditional, rtol=1e-5)


def test_signs_of_the_option_loss_terms():
    weights = jnp.full(4, 0.25)
    balanced = jnp.array([[9.0, -9.0], [9.0, -9.0], [-9.0, 9.0], [-9.0, 9.0]])
    collapsed = jnp.array([[9.0, -9.0]] * 4)
    uniform = jnp.zeros((4, 2))
    loss = lambda z: float(losses.option_loss(z, z, weights, 0.1, 1.0, 1.0)[0])  # noqa: E731
    # lambda (H(o|s,a) - H(o)): confident and balanced ~ -0.1 log 2; collapsed and uniform ~ 0.
    np.testing.assert_allclose(loss(balanced), -0.1 * math.log(2), atol=1e-4)
    assert loss(balanced) < loss(collapsed) and loss(balanced) < loss(uniform)
    # The marginal weight c multiplies H(o) only: at c = 4 the uniform assignment costs -0.3 log 2.
    value = losses.option_loss(uniform, uniform, weights, 0.1, 4.0, 0.0)[0]
    np.testing.assert_allclose(float(value), 0.1 * (math.log(2) - 4 * math.log(2)), rtol=1e-5)
    # VAT: zero where the perturbed prediction agrees; positive, and only its gradient flows to
    # the perturbed logits, where it does not.
    assert float(losses.vat_divergence(balanced, balanced)) == pytest.approx(0.0, abs=1e-6)
    assert float(losses.vat_divergence(balanced, uniform)) > 0.5
    g_clean, g_perturbed = jax.grad(losses.vat_divergence, argnums=(0, 1))(balanced, uniform)
    assert np.all(np.asarray(g_clean) == 0) and np.any(np.asarray(g_perturbed) != 0)


def test_vat_noise_scales_with_the_input():
    x = jnp.array([[0.0, 1.0, 100.0]] * 2000)
    noisy = losses.vat_inputs(jax.random.key(0), x, 0.04)
    std = np.asarray(jnp.std(noisy - x, axis=0))
    np.testing.assert_allclose(std, [0.0, 0.04, 4.0], rtol=0.1, atol=1e-7)


def test_weights_normalise_and_rank_by_advantage_over_behaviour_density():
    advantage = jnp.array([0.0, 1.0, 2.0, 2.0])
    log_b = jnp.array([0.0, 0.0, 0.0, math.log(2.0)])
    w = np.asarray(losses.advantage_weights(advantage, log_b))
    np.testing.assert_allclose(w.sum(), 1.0, rtol=1e-6)
    assert w[0] < w[1] < w[2]  # a higher advantage gets a higher weight
    np.testing.assert_allclose(w[3], w[2] / 2, rtol=1e-5)  # twice as likely under b: half
    np.testing.assert_allclose(w[1] / w[0], math.e, rtol=1e-5)
    # Shifting A changes nothing, and a large scale stays finite (the released exp(A - max A)
    # was not max-subtracted).
    shifted = np.asarray(losses.advantage_weights(advantage + 1000.0, log_b))
    np.testing.assert_allclose(shifted, w, rtol=1e-4)  # float32 at 1000
    assert np.isfinite(np.asarray(losses.advantage_weights(1000.0 * advantage, log_b))).all()


# --- TD3. ---


def test_td3_target_with_clipped_noise_by_hand():
    key = jax.random.key(3)
    mu = jnp.array([[0.0, 0.9], [-0.95, 0.1]])
    a = losses.smoothed_target_action(key, mu, 0.5, 0.2)
    noise = np.asarray(0.5 * jax.random.normal(key, mu.shape))
    expected = np.clip(np.asarray(mu) + np.clip(noise, -0.2, 0.2), -1.0, 1.0)
    np.testing.assert_allclose(np.asarray(a), expected, rtol=1e-6)
    assert np.all(np.abs(np.asarray(a) - np.asarray(mu)) <= 0.2 + 1e-6)
    # y = r + gamma (1 - terminal) min(Q1', Q2'): a true termination stops the bootstrap; a
    # time limit is no termination and bootstraps.
    q_next = jnp.array([[3.0, 5.0, 1.0], [2.0, 7.0, 4.0]])
    y = losses.td3_target(jnp.array([1.0, 1.0, 0.5]), jnp.array([0.0, 1.0, 0.0]), q_next, 0.9)
    np.testing.assert_allclose(np.asarray(y), [1 + 0.9 * 2, 1.0, 0.5 + 0.9 * 1], rtol=1e-6)


def test_signs_of_the_critic_and_actor_losses():
    q = jnp.array([[1.0, 3.0], [2.0, 2.0]])
    y = jnp.array([2.0, 2.0])
    grad = np.asarray(jax.grad(losses.critic_loss)(q, y))
    assert grad[0, 0] < 0 and grad[0, 1] > 0 and grad[1, 0] == 0  # descent moves Q toward y
    assert np.all(np.asarray(jax.grad(losses.actor_loss)(jnp.array([1.0, -1.0]))) < 0)


def test_gating_and_state_value_by_hand():
    q = jnp.array([[[1.0, 3.0]], [[0.0, 4.0]]])  # Q1, Q2 [2, B=1, K=2]
    pi = np.exp(np.asarray(losses.gating_log_probs(q[0])))
    np.testing.assert_allclose(pi, [[1 / (1 + math.e**2), math.e**2 / (1 + math.e**2)]], rtol=1e-5)
    np.testing.assert_allclose(
        float(losses.state_value(q)[0]), pi[0, 0] * 0 + pi[0, 1] * 3, rtol=1e-5
    )


def test_behaviour_density_of_the_exploration_gaussian():
    noise = jnp.array([[0.1, -0.2]])
    expected = np.sum(
        -0.5 * (np.asarray(noise) / 0.1) ** 2 - math.log(0.1 * math.sqrt(2 * math.pi))
    )
    np.testing.assert_allclose(
        float(losses.gaussian_log_density(noise, 0.1)[0]), expected, rtol=1e-5
    )


# --- The option schedule. ---

TINY = [
    "algo=adinfohrl",
    "hidden_size=8",
    "hidden_size_2=8",
    "num_options=3",
    "batch_size=4",
    "actor_batch_size=4",
    "option_batch_size=4",
    "buffer_size=400",
    "option_window=100",
    "option_updates=2",
]


@pytest.fixture(scope="module")
def chain_setup():
    cfg, _ = config.parse_overrides([*TINY, "env=chain", "num_envs=16", "chunk_steps=16"])
    algo = algorithm.make_from_config(cfg, eval_episodes=16)
    return cfg, algo


def test_options_are_reselected_exactly_every_period(chain_setup):
    cfg, algo = chain_setup
    env = envs.make_env("chain", num_envs=cfg.num_envs, episode_length=cfg.episode_length)
    state = jax.tree.map(lambda x: x[0], algo.init(algorithm.seed_keys(cfg)))
    step = jax.jit(
        functools.partial(
            acting.env_step, nets=algo.agent, env=env, section=cfg.algo_section, normalize=True
        )
    )
    period = cfg.algo_section.option_period
    changes_off, changes_on = 0, 0
    for _ in range(15):
        episode_step = np.asarray(state.env.episode_step)
        # The option chosen at s_t is due exactly where the episode has run a multiple of 3.
        np.testing.assert_array_equal(np.asarray(state.option_age), episode_step % period)
        before = np.asarray(state.option)
        state, _, _ = step(state, jnp.asarray(False))
        changed = np.asarray(state.option) != before
        changes_off += int(np.sum(changed & (episode_step % period != 0)))
        changes_on += int(np.sum(changed & (episode_step % period == 0)))
    assert changes_off == 0
    assert changes_on > 10  # an untrained gating is near uniform over 3 options


def test_evaluation_takes_the_argmax_every_period(chain_setup):
    cfg, algo = chain_setup
    state = algo.init(algorithm.seed_keys(cfg))
    trace = jax.device_get(algo.trace(state, jax.random.key(0)[None], -1))
    option, alive, beta = trace["option"][0], trace["alive"][0], trace["beta"][0]
    t = np.arange(option.shape[0])
    np.testing.assert_array_equal(beta[:, 0], ((t + 1) % 3 == 0).astype(np.float32))
    changed = (option[1:] != option[:-1]) & alive[1:]
    assert not changed[(t[1:] % 3) != 0].any()


def test_window_targets_give_the_option_steps_inline_target_and_value(chain_setup):
    # The option network's burst reads y's deterministic half and V(s) from values computed once
    # per window: with the same key, y is the one computed from scratch, and V is V.
    cfg, algo = chain_setup
    nets, section = algo.agent, cfg.algo_section
    state = jax.tree.map(lambda x: x[0], algo.init(algorithm.seed_keys(cfg)))
    keys = jax.random.split(jax.random.key(3), 4)
    n, s, a = 6, nets.observation_size, nets.action_size
    batch = update.Step(
        obs=jax.random.normal(keys[0], (n, s)),
        action=jnp.tanh(jax.random.normal(keys[1], (n, a))),
        reward=jax.random.normal(keys[2], (n,)),
        terminal=jnp.array([0.0, 1.0, 0.0, 0.0, 1.0, 0.0]),
        next_obs=jax.random.normal(keys[3], (n, s)),
        log_behaviour=jnp.zeros(n),
    )
    key = jax.random.key(4)
    inline = update.td3_targets(state.target, state.stats, batch, key, nets, section, 0.99, True)
    targets = update.window_targets(state.target, state.stats, batch, nets, True)
    drawn = update.td3_targets(
        state.target, state.stats, batch, key, nets, section, 0.99, True, targets.next
    )
    # Two programs over the same critic: each entry sums the layers' fan-ins (at most 2 x 8
    # here) and a softmax over the K options.
    terms = s + a + 2 * 8 + 4
    np.testing.assert_allclose(drawn, inline, **tolerances.float32(terms, inline))
    x = acting.network_inputs(state.stats, batch.obs, True)
    _, q_twin = acting.option_actions_and_values(nets, state.target, x)
    value = losses.state_value(q_twin)
    np.testing.assert_allclose(targets.value, value, **tolerances.float32(terms, value))


def test_the_option_burst_moves_only_the_option_network(chain_setup):
    # What makes computing the window's targets once valid: nothing they read changes while the
    # option network trains on the window.
    cfg, algo = chain_setup
    state = jax.tree.map(lambda x: x[0], algo.init(algorithm.seed_keys(cfg)))
    fill = cfg.algo_section.option_window
    data = jax.tree.map(
        lambda x: jax.random.normal(jax.random.key(5), x.shape, x.dtype), state.buffer.data
    )
    state = state.replace(buffer=state.buffer.replace(data=data, position=fill, size=fill))
    burst = jax.jit(functools.partial(adinfohrl_algorithm.option_updates, nets=algo.agent, cfg=cfg))
    after, _ = burst(state, jax.random.key(6))

    def same(a, b) -> bool:
        pairs = zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
        return all(np.array_equal(x, y) for x, y in pairs)

    assert same(state.target, after.target)
    assert same(state.stats, after.stats)
    assert same(state.params.actor, after.params.actor)
    assert same(state.params.critic, after.params.critic)
    assert not same(state.params.option, after.params.option)


def test_config_keys_refuse_and_round_trip():
    with pytest.raises(config.ConfigError, match=r"^option_window=900: expected at most buffer"):
        config.parse_overrides(["algo=adinfohrl", "buffer_size=800", "option_window=900"])
    with pytest.raises(
        config.ConfigError, match=r"^exploration_noise=0.0: expected a finite number > 0"
    ):
        config.parse_overrides(["algo=adinfohrl", "exploration_noise=0"])
    with pytest.raises(config.ConfigError, match=r"^mi_weight is a key of algo=adinfohrl, not of"):
        config.parse_overrides(["mi_weight=0.5"])
    cfg, _ = config.parse_overrides(["algo=adinfohrl", "env=chain", "mi_weight=0.5"])
    saved = json.loads(json.dumps(config_format.to_dict(cfg)))
    assert config_format.from_dict(saved) == cfg and cfg.algo_section.mi_weight == 0.5
    assert cfg.algo_section.hidden_size == 400 and cfg.algo_section.option_period == 3


def test_a_config_saved_before_output_init_scale_keeps_its_initialisation():
    cfg, _ = config.parse_overrides(["algo=adinfohrl", "env=chain"])
    assert cfg.algo_section.output_init_scale == 0.003  # the reference code's
    # Saved in format 2 (every key flat), before the key existed: it trained with LeCun (0).
    saved = {**config_format.flat(config_format.to_dict(cfg)), config_format.FORMAT_KEY: 2}
    del saved["output_init_scale"]
    assert config_format.from_dict(saved).algo_section.output_init_scale == 0.0
    saved["output_init_scale"] = 0.01
    assert config_format.from_dict(saved).algo_section.output_init_scale == 0.01


# --- Learning and the host loop. ---

BANDIT_LEARN = [
    *TINY[:1],
    "env=bandit",
    "hidden_size=16",
    "hidden_size_2=16",
    "num_options=2",
    "num_envs=4",
    "batch_size=32",
    "actor_batch_size=32",
    "buffer_size=2000",
    "random_steps=200",
    "learning_starts=200",
    "updates_per_step=2",
    "option_window=500",
    "option_updates=20",
    "option_batch_size=32",
    "chunk_steps=1000",
    "total_steps=4000",
    "eval_episodes=4",
]


@pytest.fixture(scope="module")
def bandit_run():
    cfg, chunks, figures = helpers.train_and_evaluate(BANDIT_LEARN)
    return cfg, chunks[-1], figures


def test_learns_the_bandit(bandit_run):
    _, _, figures = bandit_run
    # r(a) = 1 - (a - 0.5)^2: 0.99 is within 0.1 of a* = 0.5 (envs/probe.py).
    assert float(figures["eval/episode_return"][0]) > 0.99


def test_chunk_counts_updates(bandit_run):
    cfg, metrics, _ = bandit_run
    s = cfg.algo_section
    assert int(metrics["counters/env_steps"][0]) == cfg.total_steps
    steps = cfg.chunk_steps // cfg.num_envs
    assert float(metrics["count/updates"][0]) == steps * s.updates_per_step
    windows = cfg.chunk_steps // s.option_window
    assert float(metrics["count/option_updates"][0]) == windows * s.option_updates
    assert int(metrics["counters/nonfinite_updates"][0]) == 0
    assert np.isfinite(metrics["option/information"][0])


RESUME = helpers.override(
    TINY,
    "env=bandit",
    "num_options=2",
    "num_envs=4",
    "num_seeds=2",
    "random_steps=100",
    "learning_starts=8",
    "updates_per_step=1",
)


# (a 600-step run, the same run stopped at 400 and resumed to 600)
resume_runs = helpers.straight_and_resumed_fixture("adinfohrl", RESUME)


def test_train_runs_checkpoints_and_resumes_exactly(resume_runs):
    saved = helpers.resumed_like_straight(
        *resume_runs, {"eval/option_duration", "eval/option_usage", "eval/switches_per_1000"}
    )
    assert saved["algo"] == "adinfohrl" and saved["algo_section"]["option_window"] == 100
