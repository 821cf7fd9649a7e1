"""`update_step` and the assigner's steps (update.py) on the bandit probe env with a tiny config.

The jitted functions are built once per session (helpers.bandit_setup) and shared by the tests.
"""

import dataclasses
import functools

import chex
import helpers
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
import tolerances

from soc_jax import algorithm, normalization
from soc_jax import buffer as buffer_lib
from soc_jax import config as config_lib
from soc_jax.algos.soc import algorithm as soc_algorithm
from soc_jax.algos.soc import update, variants
from soc_jax.algos.soc.networks import Assigner
from soc_jax.algos.soc.types import SOCState
from soc_jax.config import ENV_PRESETS, Config

B = 4


@pytest.fixture(scope="module")
def setup() -> helpers.Setup:
    return helpers.bandit_setup(helpers.tiny_config())


@pytest.fixture(scope="module")
def state0(setup) -> SOCState:
    return setup.init(jax.random.key(0))


@pytest.fixture(scope="module")
def batch():
    action = jnp.array([[-0.5], [0.0], [0.5], [1.0]])  # [B, A]
    return helpers.bandit_batch(action, jnp.array([0, 1, 0, 1]))


def _stack(*trees):
    """Trees -> one tree with a leading seed axis."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def _shapes_and_dtypes(tree):
    return jax.tree.map(lambda x: (x.shape, x.dtype, getattr(x, "weak_type", False)), tree)


def _assert_all_finite(tree) -> None:
    for leaf in jax.tree.leaves(tree):
        assert np.all(np.isfinite(leaf)), leaf


def test_update_step_keeps_tree_and_counts(setup, state0, batch):
    live = batch._replace(terminal=jnp.array([0.0, 0.0, 1.0, 1.0]))  # beta gets a gradient
    new, metrics = setup.update(state0, live)
    # Same structure, shapes, dtypes and weak types: the state can be fed back without retracing.
    assert _shapes_and_dtypes(new) == _shapes_and_dtypes(state0)
    assert int(new.counters.step) == int(state0.counters.step) + 1
    assert int(new.counters.nonfinite_updates) == 0
    assert int(new.counters.env_steps) == int(state0.counters.env_steps)  # no env step here
    assert not np.array_equal(jax.random.key_data(new.key), jax.random.key_data(state0.key))
    for name in ("policy", "critic", "termination", "log_alpha"):
        before, after = getattr(state0.params, name), getattr(new.params, name)
        assert any(
            not np.array_equal(a, b)
            for a, b in zip(jax.tree.leaves(before), jax.tree.leaves(after), strict=True)
        ), name
    # Polyak with tau = 0.005 and the arguments the right way round: the target moves 0.5% of
    # the way to the new critic (it started equal to the online critic).
    tau = setup.cfg.algo_section.tau
    expected = jax.tree.map(
        lambda q, t: tau * q + (1.0 - tau) * t, new.params.critic, state0.target_critic
    )
    # Two terms an entry, each about the size of the parameter: a few ulps apart at most.
    chex.assert_trees_all_close(new.target_critic, expected, **tolerances.float32(2, 1.0))
    chex.assert_trees_all_equal(new.buffer, state0.buffer)  # the update reads no buffer
    assert all(jnp.shape(v) == () for v in metrics.values())
    _assert_all_finite((new.params, metrics))


def test_update_step_traced_once(setup, state0, batch):
    state, _ = setup.update(state0, batch)
    traces = len(setup.traces)
    for i in range(3):  # fed back, with new values of the same shapes
        action = jnp.full((B, 1), 0.1 * i, jnp.float32)  # not weak-typed, as the env's
        state, _ = setup.update(state, helpers.bandit_batch(action, jnp.array([1, 0, 1, 0])))
    assert len(setup.traces) == traces
    assert int(state.counters.step) == 4


@pytest.fixture(scope="module")
def vupdate(setup):
    """update_step vmapped over a leading seed axis of the state, run under the key reuse checker
    (one compile, shared by the two tests that use it)."""
    fn = jax.jit(
        jax.vmap(
            functools.partial(update.update_step, agent=setup.agent, cfg=setup.cfg),
            in_axes=(0, None),
        )
    )

    def checked(states, batch):
        with jax.debug_key_reuse(True):
            return fn(states, batch)

    return checked


def test_update_step_vmapped_over_seeds(setup, state0, batch, vupdate):
    s1 = setup.init(jax.random.key(1))
    # Seed 1, and seed 0's params with seed 1's key: equal params must not give equal results
    # when the keys differ (the reused-key bug that makes all seeds identical).
    same_key = state0.replace(key=s1.key)
    new, metrics = vupdate(_stack(s1, same_key), batch)
    np.testing.assert_array_equal(new.counters.step, np.ones(2))
    # The vmapped program sums in its own order: a gradient entry adds the batch and the
    # layers' fan-ins, and Adam's first step moves a parameter of size ~1 by lr times a ratio
    # of such sums.
    tol = tolerances.float32(B + 2 * setup.cfg.algo_section.hidden_size + 4, 1.0)
    for i, state in enumerate((s1, same_key)):  # each slice is that seed's own update
        solo, solo_metrics = setup.update(state, batch)
        chex.assert_trees_all_close(
            jax.tree.map(lambda x, i=i: x[i], new.params), solo.params, **tol
        )
        np.testing.assert_allclose(
            metrics["policy/loss"][i],
            solo_metrics["policy/loss"],
            **tolerances.float32(
                B + 2 * setup.cfg.algo_section.hidden_size + 4, solo_metrics["policy/loss"]
            ),
        )
    critic_leaf = jax.tree.leaves(new.params.critic)[0]
    assert not np.allclose(critic_leaf[0], critic_leaf[1])  # the two seeds differ
    own_key, _ = setup.update(state0, batch)  # seed 0's params with its own key
    assert not np.allclose(
        jax.tree.leaves(own_key.params.policy)[0], jax.tree.leaves(new.params.policy)[0][1]
    )


def test_update_step_under_key_reuse_checker(setup, batch, vupdate):
    states = _stack(setup.init(jax.random.key(3)), setup.init(jax.random.key(4)))
    states, m1 = vupdate(states, batch)  # the checker is on inside `vupdate`
    states, m2 = vupdate(states, batch)
    _assert_all_finite((m1, m2))
    np.testing.assert_array_equal(states.counters.step, np.full(2, 2))
    with pytest.raises(jax.errors.KeyReuseError):  # the checker is live: a reused key is caught
        vupdate(states, batch)
        vupdate(states, batch)


def test_one_option_trains_no_termination_head_and_no_assigner():
    """K = 1: beta changes nothing (V_Omega = Q_Omega), so the termination head is not trained
    and its optimizer holds no state; the option of every tuple is 0 without the assigner."""
    one = helpers.bandit_setup(helpers.tiny_config(num_options=1))
    state = one.init(jax.random.key(0))
    batch = helpers.bandit_batch(jnp.array([[-0.5], [0.0], [0.5], [1.0]]), jnp.zeros(B, jnp.int32))
    new, metrics = one.update(state, batch._replace(terminal=jnp.array([0.0, 0.0, 1.0, 1.0])))
    chex.assert_trees_all_equal(new.params.termination, state.params.termination)
    assert not any(name.startswith("termination/") for name in metrics)
    assert "nonfinite/termination" not in metrics and metrics["nonfinite/critic"] == 0.0
    for name in ("policy", "critic", "log_alpha"):
        before, after = getattr(state.params, name), getattr(new.params, name)
        assert not np.array_equal(jax.tree.leaves(before)[0], jax.tree.leaves(after)[0]), name
    # The assigner's state never enters a K = 1 chunk: a ready assigner changes no update.
    ready = state.replace(assigner=state.assigner.replace(ready=jnp.ones((), jnp.bool_)))
    chex.assert_trees_all_equal(
        one.update(ready, batch)[0].params, one.update(state, batch)[0].params
    )


def test_one_seed_runs_unbatched_with_the_vmapped_interface():
    """over_seeds(fn, 1, ...) squeezes and restores the seed axis; it equals the vmapped fn."""
    fn = lambda tree, scale: {"y": tree["x"] * scale + jnp.sum(tree["x"])}  # noqa: E731
    tree = {"x": jnp.arange(6.0).reshape(1, 2, 3)}
    solo = algorithm.over_seeds(fn, 1, (0, None))(tree, 2.0)
    batched = jax.vmap(fn, in_axes=(0, None))(tree, 2.0)
    chex.assert_trees_all_close(solo, batched)
    chex.assert_shape(solo["y"], (1, 2, 3))


def test_nonfinite_reward_skips_update(setup, state0, batch):
    bad = batch._replace(reward=batch.reward.at[1].set(jnp.nan))
    state, metrics = setup.update(state0, bad)
    chex.assert_trees_all_equal(
        (state.params, state.opt, state.target_critic),
        (state0.params, state0.opt, state0.target_critic),
    )
    c = state.counters
    assert (int(c.step), int(c.nonfinite_updates), int(c.consecutive_nonfinite)) == (1, 1, 1)
    assert float(metrics["nonfinite/critic"]) == 1.0
    # The NaN is in r only: the policy, temperature and termination losses stayed finite.
    for name in ("policy", "alpha", "termination"):
        assert float(metrics[f"nonfinite/{name}"]) == 0.0, name
    state, _ = setup.update(state, bad)
    c = state.counters
    assert (int(c.nonfinite_updates), int(c.consecutive_nonfinite)) == (2, 2)
    chex.assert_trees_all_equal(state.params, state0.params)
    state, metrics = setup.update(state, batch)  # a finite batch: learning resumes
    c = state.counters
    assert (int(c.step), int(c.nonfinite_updates), int(c.consecutive_nonfinite)) == (3, 2, 0)
    assert float(metrics["nonfinite/critic"]) == 0.0
    assert not np.array_equal(
        jax.tree.leaves(state.params.critic)[0], jax.tree.leaves(state0.params.critic)[0]
    )


def test_truncation_flag_is_ignored_by_the_update(setup, state0, batch):
    # Not terminal: the target bootstraps. Flipping `truncated` must change nothing at all.
    live = batch._replace(terminal=jnp.array([0.0, 0.0, 1.0, 1.0]))
    truncated = live._replace(truncated=jnp.array([1.0, 0.0, 1.0, 0.0]))
    new_live, m_live = setup.update(state0, live)
    new_truncated, m_truncated = setup.update(state0, truncated)
    chex.assert_trees_all_equal((new_live, m_live), (new_truncated, m_truncated))
    _, m_terminal = setup.update(state0, batch)  # while `terminal` does change the target
    assert float(m_terminal["critic/target"]) != float(m_live["critic/target"])


def test_training_options_follow_the_assigner_once_ready(setup, state0, batch):
    agent, cfg = setup.agent, setup.cfg
    np.testing.assert_array_equal(
        update.training_options(state0, batch, agent, cfg), batch.option
    )  # not ready: the executed option
    x = update.assigner_inputs(state0, batch.obs, batch.action, setup.cfg)
    z, _ = agent.assigner.apply(state0.assigner.params, x, method=Assigner.encode)  # [B, d]
    for near in (0, 1):  # put centre `near` on the first latent point, the other one far away
        centres = jnp.stack([z[0], z[0] + 100.0])[jnp.array([near, 1 - near])]
        params = update._set_centres(state0.assigner.params, centres)
        ready = state0.replace(
            assigner=state0.assigner.replace(params=params, ready=jnp.ones((), bool))
        )
        np.testing.assert_array_equal(
            update.training_options(ready, batch, agent, cfg), jnp.full(B, near)
        )
        executed = config_lib.replace(cfg, option_assignment="executed")
        executed_agent = dataclasses.replace(
            agent, variants=variants.from_section(executed.algo_section, agent.has_options)
        )
        np.testing.assert_array_equal(
            update.training_options(ready, batch, executed_agent, executed), batch.option
        )


def test_balanced_assignment_leaves_no_option_without_tuples(setup, state0, batch):
    agent = setup.agent
    x = update.assigner_inputs(state0, batch.obs, batch.action, setup.cfg)
    z, _ = agent.assigner.apply(state0.assigner.params, x, method=Assigner.encode)
    # Centre 0 on the first latent point, centre 1 far away: argmax q puts every tuple in 0.
    params = update._set_centres(state0.assigner.params, jnp.stack([z[0], z[0] + 100.0]))
    ready = state0.replace(assigner=state0.assigner.replace(params=params, ready=jnp.bool_(True)))
    plain = update.training_options(ready, batch, agent, setup.cfg)
    np.testing.assert_array_equal(plain, jnp.zeros(B))
    balanced_cfg = config_lib.replace(setup.cfg, dec_balance_iterations=20)
    balanced = update.training_options(ready, batch, agent, balanced_cfg)
    # Balance is of the target's mass (tests/test_clustering.py); its argmax need not split a
    # batch of 4 exactly, but leaves no option without tuples.
    assert set(np.asarray(balanced).tolist()) == {0, 1}
    # The tuple nearest centre 0 keeps it: the first latent point sits on it.
    assert int(balanced[0]) == 0


def test_a_state_only_assigner_gives_every_action_at_a_state_the_same_option(batch):
    state_only = helpers.bandit_setup(helpers.tiny_config(assigner_input="state"))
    agent, cfg = state_only.agent, state_only.cfg
    state = state_only.init(jax.random.key(0))
    assert agent.assigner.input_size == agent.observation_size
    x = update.assigner_inputs(state, batch.obs, batch.action, cfg)
    z, _ = agent.assigner.apply(state.assigner.params, x, method=Assigner.encode)
    # Centres on two of the latent points, the assigner ready: each tuple takes its cluster.
    params = update._set_centres(state.assigner.params, jnp.stack([z[0], z[0] + 100.0]))
    ready = state.replace(assigner=state.assigner.replace(params=params, ready=jnp.bool_(True)))
    # The bandit has one observation for every tuple; its four actions differ.
    assert np.unique(np.asarray(batch.obs)).size == 1 and np.unique(batch.action).size == 4
    chosen = update.training_options(ready, batch, agent, cfg)
    assert np.unique(np.asarray(chosen)).size == 1
    # The assigner sees one point: x is the same row for every tuple.
    np.testing.assert_allclose(x, jnp.broadcast_to(x[:1], x.shape))


def test_assigner_init_and_step(setup, state0):
    agent, cfg = setup.agent, setup.cfg
    data = helpers.random_bandit_batch(jax.random.key(4), 40, cfg.num_options)  # > window 32
    stats = normalization.update_stats(state0.stats, jnp.concatenate([data.obs, data.action], -1))
    state = state0.replace(buffer=buffer_lib.add(state0.buffer, data), stats=stats)

    @jax.jit  # one program for both: compiles faster than two
    def init_then_step(state, k_init, k_step):
        ready, m_init = update.assigner_init(state, k_init, agent, cfg)
        stepped, m_step = update.assigner_step(ready, k_step, jnp.int32(1), agent, cfg)
        return ready, m_init, stepped, m_step

    ready, m_init, stepped, m_step = init_then_step(state, jax.random.key(5), jax.random.key(6))
    assert _shapes_and_dtypes(ready) == _shapes_and_dtypes(state)
    assert bool(ready.assigner.ready) and not bool(state.assigner.ready)
    assert int(ready.assigner.updates) == 0  # pre-training is not counted as DEC updates
    centres = ready.assigner.params["params"]["centres"]  # [K, d]
    chex.assert_shape(centres, (cfg.num_options, cfg.algo_section.latent_dim))
    assert not np.allclose(centres, state.assigner.params["params"]["centres"])  # k-means ran
    # k-means++ seeds are latent points and Lloyd moves centres to means of latent points, so
    # every centre lies in the bounding box of the window's latents.
    x = update.assigner_inputs(
        ready, ready.buffer.data.obs[:40], ready.buffer.data.action[:40], setup.cfg
    )
    z, _ = agent.assigner.apply(
        ready.assigner.params, x[-cfg.algo_section.assigner_window :], method=Assigner.encode
    )
    assert np.all(centres >= z.min(0) - 1e-6) and np.all(centres <= z.max(0) + 1e-6)
    chex.assert_trees_all_equal(ready.params, state.params)  # the main params are untouched
    _assert_all_finite((ready.assigner.params, m_init))

    assert _shapes_and_dtypes(stepped) == _shapes_and_dtypes(state)
    assert int(stepped.assigner.updates) == cfg.algo_section.assigner_updates
    assert bool(stepped.assigner.ready)
    assert float(m_step["assigner/nonfinite"]) == 0.0
    assert int(ready.assigner.consecutive_skips) == int(stepped.assigner.consecutive_skips) == 0
    _assert_all_finite((stepped.assigner.params, m_step))
    moved = jax.tree.map(
        lambda a, b: not np.array_equal(a, b), stepped.assigner.params, ready.assigner.params
    )
    assert all(jax.tree.leaves(moved))  # every assigner leaf, centres included, was trained


def test_assigner_steps_to_non_finite_parameters_are_skipped_and_counted_in_a_row(setup, state0):
    """At an infinite learning rate every DEC step would give non-finite parameters: each is
    skipped, the networks and optimiser stay as they were, and the count of steps skipped in a
    row grows by `assigner_updates` a phase (the host loop stops at max_nonfinite)."""
    cfg = setup.cfg
    agent = dataclasses.replace(setup.agent, assigner_tx=optax.adam(float("inf")))
    data = helpers.random_bandit_batch(jax.random.key(4), 40, cfg.num_options)
    state = state0.replace(buffer=buffer_lib.add(state0.buffer, data))
    step = jax.jit(functools.partial(update.assigner_step, agent=agent, cfg=cfg))
    once, m_once = step(state, jax.random.key(1), jnp.int32(1))
    twice, _ = step(once, jax.random.key(2), jnp.int32(2))
    n = cfg.algo_section.assigner_updates
    assert float(m_once["assigner/nonfinite"]) == 1.0
    assert (int(once.assigner.consecutive_skips), int(twice.assigner.consecutive_skips)) == (
        n,
        2 * n,
    )

    # The networks and the optimiser as they were; the centres move only by the k-means refit.
    def networks(params):
        return {k: v for k, v in params["params"].items() if k != "centres"}

    chex.assert_trees_all_equal(networks(twice.assigner.params), networks(state.assigner.params))
    chex.assert_trees_all_equal(twice.assigner.opt, state.assigner.opt)


def test_bandit_critic_learns_the_reward():
    # The bandit preset as is. Every step terminates and rewards are exact, so Q(s, a) -> r(a)
    # whatever the entropy term: r(0.5) = 1, r(0) = 0.75, r(-0.5) = 0, r(0.9) = 0.84.
    cfg = config_lib.replace(Config(), env="bandit", **ENV_PRESETS["bandit"])
    setup = helpers.bandit_setup(cfg)

    @jax.jit  # one program (init, fill, 1000 updates): compiles faster than three
    def train(key):
        k_init, k_data, k_updates = jax.random.split(key, 3)
        state = soc_algorithm.init_state(k_init, setup.agent, setup.env, cfg)
        data = helpers.random_bandit_batch(k_data, 1024, cfg.num_options)  # uniform actions
        state = state.replace(buffer=buffer_lib.add(state.buffer, data))

        def one(state, k_sample):
            minibatch = buffer_lib.sample(state.buffer, k_sample, cfg.algo_section.batch_size)
            state, metrics = update.update_step(state, minibatch, setup.agent, cfg)
            return state, metrics["critic/loss"]

        return jax.lax.scan(one, state, jax.random.split(k_updates, 1000))

    state, critic_loss = train(jax.random.key(7))
    assert float(jnp.mean(critic_loss[-100:])) < 0.01 * float(jnp.mean(critic_loss[:10]))
    action = jnp.array([[0.5], [0.0], [-0.5], [0.9]])
    obs = update.net_inputs(state, jnp.ones((4, 1)), cfg)
    q = setup.agent.critic.apply(state.params.critic, obs, action)  # [2, 4, K]
    r = helpers.bandit_reward(action)  # [1, 0.75, 0, 0.84]
    np.testing.assert_allclose(r, jnp.array([1.0, 0.75, 0.0, 0.84]), rtol=1e-6)
    # Every member and every head (both options acted uniformly) within 0.05 (seen: 0.006).
    np.testing.assert_allclose(q, jnp.broadcast_to(r[None, :, None], q.shape), atol=0.05)
