"""`option_usage_balance`: a per-option bias on pi_Omega's logits, learned by dual ascent until
every option runs 1/K of the steps."""

import functools

import helpers
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import tolerances

from soc_jax import config, options
from soc_jax.algos.soc import algorithm as soc_algorithm
from soc_jax.algos.soc import policy_over_options, rollout, targets

# A bias or action computed while acting, against the same computed here: two programs whose
# sums run over the networks' fan-ins (obs + action, two hidden layers) and a mean over the envs.
ACTING_TERMS = 2 + 2 * helpers.TINY["hidden_size"] + helpers.TINY["num_envs"]


def test_balance_step_hand_computed():
    bias = jnp.zeros(2)
    # Three of four envs run option 0: usage [0.75, 0.25], so b moves by rate * [-0.25, 0.25].
    new = policy_over_options.balance_step(bias, jnp.array([0, 0, 0, 1]), 0.1)
    np.testing.assert_allclose(new, [-0.025, 0.025], rtol=1e-6)
    # Centred: a balanced step from an off-centre bias only removes its mean.
    np.testing.assert_allclose(
        policy_over_options.balance_step(jnp.array([1.0, 3.0]), jnp.array([0, 1]), 0.1), [-1.0, 1.0]
    )


def test_the_bias_balances_usage_where_one_option_dominates_everywhere():
    """Option 0's value is higher at every state by 10 temperatures: unbiased, pi_Omega runs it
    on all but 0.005 % of the draws. The learned bias brings each option to half the steps."""
    n, t = 64, 0.1
    q = jnp.stack([jnp.ones(n), jnp.zeros(n)], axis=-1)

    def step(bias, key):
        option = options.choose_options(key, q, t, 0.0, bias)
        return policy_over_options.balance_step(bias, option, 0.05), jnp.mean(option == 0)

    bias, share = jax.lax.scan(step, jnp.zeros(2), jax.random.split(jax.random.key(0), 3000))
    assert float(share[0]) > 0.99
    np.testing.assert_allclose(float(jnp.mean(share[-500:])), 0.5, atol=0.05)
    np.testing.assert_allclose(float(bias[1] - bias[0]), 1.0 / t, atol=1.0)


def test_greedy_choice_and_pi_omega_read_the_bias():
    q = jnp.array([[1.0, 0.5], [1.0, 0.9]])
    bias = jnp.array([0.0, 0.3])  # in units of T = 0.5: +0.15 of value for option 1
    np.testing.assert_array_equal(options.greedy_options(q, 0.5, bias), [0, 1])
    np.testing.assert_array_equal(options.greedy_options(q), [0, 0])
    pi, v = targets.option_distribution(q, 0.5, bias)
    expected = jax.nn.softmax(q / 0.5 + bias, axis=-1)
    np.testing.assert_allclose(pi, expected, rtol=1e-6)
    np.testing.assert_allclose(v, jnp.sum(expected * q, -1), rtol=1e-6)


@pytest.fixture(scope="module")
def balanced():
    return helpers.bandit_setup(helpers.tiny_config(option_usage_balance=0.1))


def test_acting_moves_the_bias_and_updates_leave_it(balanced):
    state = balanced.init(jax.random.key(0))
    np.testing.assert_array_equal(state.params.option_bias, np.zeros(2))
    batch = helpers.random_bandit_batch(jax.random.key(1), helpers.TINY["batch_size"], 2)
    # A bias away from zero, so that a gradient step that moved it would show.
    state = state.replace(params=state.params.replace(option_bias=jnp.array([-0.2, 0.2])))
    new, _ = balanced.update(state, batch._replace(terminal=jnp.zeros(4)))
    np.testing.assert_array_equal(new.params.option_bias, state.params.option_bias)
    step = jax.jit(
        functools.partial(
            rollout.env_step, agent=balanced.agent, env=balanced.env, cfg=balanced.cfg
        )
    )
    acted, transition, _ = step(state, jax.random.key(2), np.bool_(True))
    expected = policy_over_options.balance_step(state.params.option_bias, transition.option, 0.1)
    np.testing.assert_allclose(acted.params.option_bias, expected, rtol=1e-6)


def test_no_balance_adds_nothing_to_the_params():
    state = helpers.bandit_setup(helpers.tiny_config()).init(jax.random.key(0))
    assert state.params.option_bias is None


def _constant_values(params, heads):
    """`params` whose critics answer Q_i(s, a) = heads[i] [K] at every (s, a) (zero weights, the
    output layer's bias heads[i]), with alpha = e^-80: acting's one-draw Q_Omega(s, w) =
    min_i heads[i][w] - alpha_w log pi(a_w | s, w) is then min_i heads[i][w] at every state,
    whatever the action drawn."""
    critic = jax.tree.map(jnp.zeros_like, params.critic)
    critic["params"]["Vmap_CriticMember_0"]["MLP_0"]["Dense_2"]["bias"] = jnp.array(heads)
    return params.replace(critic=critic, log_alpha=jnp.full_like(params.log_alpha, -80.0))


# Critic 0 answers (0.5, -0.3), critic 1 (0.9, -0.1): Q_Omega is their minimum, (0.5, -0.3), at
# every state. At T = 0.5 the logits are (1.0, -0.6): a lead of 1.6 everywhere, whose balancing
# potentials are minus the centred logits, g = (-0.8, 0.8).
HEADS = [[0.5, -0.3], [0.9, -0.1]]
HEADS_POTENTIALS = np.array([-0.8, 0.8])
# The fixed T of the Sinkhorn setups below: not 1, so that a value not divided by T shows.
USAGE_TEMPERATURE = 0.5


@pytest.fixture(scope="module")
def sinkhorn_acting():
    """A bandit setup that balances usage by Sinkhorn potentials of the envs' states at T = 0.5,
    and its jitted env step."""
    setup = helpers.bandit_setup(
        helpers.tiny_config(
            option_usage_balance=0.1,
            option_usage_rule="sinkhorn",
            option_temperature=USAGE_TEMPERATURE,
        )
    )
    step = jax.jit(
        functools.partial(rollout.env_step, agent=setup.agent, env=setup.env, cfg=setup.cfg)
    )
    return setup, step


# --- option_usage_rule=sinkhorn: the potentials that balance the current states' logits. ---


def test_the_first_sinkhorn_step_is_the_logit_adjustment():
    """One column step is b = -log p centred, p the marginal mean softmax(logits)."""
    logits = 2.0 * jax.random.normal(jax.random.key(0), (16, 3))
    log_marginal = jnp.log(jnp.mean(jax.nn.softmax(logits, axis=-1), axis=0))
    np.testing.assert_allclose(
        policy_over_options.balancing_potentials(logits, iterations=1),
        -(log_marginal - jnp.mean(log_marginal)),
        **tolerances.float32(16 + 3, logits),  # a softmax over 3, a mean over 16 rows
    )


def test_sinkhorn_balances_a_lead_that_varies_by_state_where_the_adjustment_does_not():
    """Option 0 leads at every state by a gap spread evenly over (0, 4) temperatures. Equal soft
    shares need b_1 - b_0 = 2, the gap's centre (sigmoid(x) - 1/2 is odd), and then option 1 is
    the argmax at the half of the states with the smaller gaps. One adjustment step sets
    b_1 - b_0 = log(p_0 / p_1), p_0 = mean sigmoid(gap) = (log(1 + e^4) - log 2) / 4 = 0.8313,
    so b_1 - b_0 = 1.595 and option 0 keeps (log(1 + e^2.405) - log(1 + e^-1.595)) / 4 = 0.577 of
    the soft choice and the argmax at the 60 % of the states whose gap exceeds 1.595."""
    n = 400
    gap = jnp.linspace(0.0, 4.0, n + 2)[1:-1]
    logits = jnp.stack([gap, jnp.zeros(n)], axis=-1)
    g = policy_over_options.balancing_potentials(logits)
    np.testing.assert_allclose(float(g[1] - g[0]), 2.0, atol=1e-3)
    soft = jnp.mean(jax.nn.softmax(logits + g, axis=-1), axis=0)
    np.testing.assert_allclose(soft, [0.5, 0.5], atol=1e-3)
    greedy = options.greedy_options(logits, 1.0, g)
    np.testing.assert_allclose(float(jnp.mean(greedy == 0)), 0.5, atol=0.01)
    assert int(greedy[0]) == 1 and int(greedy[-1]) == 0
    adjusted = policy_over_options.balancing_potentials(logits, iterations=1)
    np.testing.assert_allclose(float(adjusted[1] - adjusted[0]), 1.595, atol=2e-3)
    soft = jnp.mean(jax.nn.softmax(logits + adjusted, axis=-1), axis=0)
    np.testing.assert_allclose(float(soft[0]), 0.577, atol=2e-3)
    greedy = options.greedy_options(logits, 1.0, adjusted)
    np.testing.assert_allclose(float(jnp.mean(greedy == 0)), 0.601, atol=0.01)


def test_sinkhorn_potentials_answer_only_differences_between_options():
    """A constant added to one state's logits changes nothing (at any iteration count); c_w
    added to option w's logits at every state moves the converged g_w by -c_w (centred)."""
    logits = 3.0 * jax.random.normal(jax.random.key(1), (32, 4))
    g = policy_over_options.balancing_potentials(logits)
    per_state = 5.0 * jax.random.normal(jax.random.key(2), (32, 1))
    np.testing.assert_allclose(
        policy_over_options.balancing_potentials(logits + per_state), g, atol=1e-4
    )
    c = jnp.array([4.0, 0.0, -1.0, 0.5])
    converged = policy_over_options.balancing_potentials(logits, iterations=300)
    np.testing.assert_allclose(
        policy_over_options.balancing_potentials(logits + c, iterations=300),
        converged - (c - jnp.mean(c)),
        atol=1e-4,
    )


def test_sinkhorn_step_is_a_running_mean_of_the_potentials():
    """Option 0 leads by 2 at every state: its potentials are (-1, 1), so at rate 0.25 b =
    (0.4, -0.4) moves to 0.75 b + 0.25 (-1, 1) = (0.05, -0.05). States that prefer each option
    equally need none: b decays by 1 - rate. Rate 1 forgets b, and b = (-1, 1) is the fixed
    point at any rate (a step b + rate g, or one on the biased logits, would move it)."""
    bias = jnp.array([0.4, -0.4])
    lead = jnp.array([[2.0, 0.0]] * 8)
    np.testing.assert_allclose(
        policy_over_options.sinkhorn_step(bias, lead, 0.25), [0.05, -0.05], atol=1e-6
    )
    even = jnp.array([[1.5, 0.0], [0.0, 1.5]] * 4)
    np.testing.assert_allclose(
        policy_over_options.sinkhorn_step(bias, even, 0.25), [0.3, -0.3], atol=1e-6
    )
    np.testing.assert_allclose(
        policy_over_options.sinkhorn_step(bias, lead, 1.0), [-1.0, 1.0], atol=1e-6
    )
    for rate in (0.25, 0.5):
        np.testing.assert_allclose(
            policy_over_options.sinkhorn_step(jnp.array([-1.0, 1.0]), lead, rate),
            [-1.0, 1.0],
            atol=1e-6,
        )


def test_acting_sets_the_bias_from_the_unbiased_logits_sinkhorn_potentials(sinkhorn_acting):
    """b <- 0.9 b + 0.1 g, g the potentials of the envs' Q_Omega / T without b. On HEADS' values
    g = (-0.8, 0.8), so b = (-0.3, 0.3) moves to (-0.35, 0.35); the potentials of the biased
    logits would give (-0.32, 0.32), those of Q_Omega without / T (-0.31, 0.31), of the larger
    critic (-0.37, 0.37)."""
    setup, step = sinkhorn_acting
    state = setup.init(jax.random.key(0))
    old = np.array([-0.3, 0.3], np.float32)

    def acted_bias(params, bias, learning=True):
        s = state.replace(params=params.replace(option_bias=jnp.asarray(bias)))
        return np.asarray(step(s, jax.random.key(4), np.bool_(learning))[0].params.option_bias)

    constant = _constant_values(state.params, HEADS)
    np.testing.assert_allclose(
        acted_bias(constant, old), 0.9 * old + 0.1 * HEADS_POTENTIALS, atol=1e-5
    )
    # On the initial networks, whose values vary by state and draw, the step is the same running
    # mean: what b moves to, less 0.9 b, is centred, and the same whatever b (the same key).
    moved = [acted_bias(state.params, b) - 0.9 * b for b in (old, np.float32([0.5, -0.5]))]
    np.testing.assert_allclose(moved[0], moved[1], atol=1e-6)
    np.testing.assert_allclose(np.sum(moved[0]), 0.0, atol=1e-6)
    assert np.max(np.abs(moved[0])) > 1e-3
    # The warm-up's uniform choice has potentials 0: b decays towards 0.
    np.testing.assert_allclose(acted_bias(constant, old, learning=False), 0.9 * old, rtol=1e-6)


# --- option_usage_states=recent: potentials over recent buffer states, on the current networks.


# Sinkhorn potentials solved over 6 states drawn from the newest 8 transitions, at rate 0.5, of
# values at T = 0.5.
RECENT_KEYS = {
    "option_temperature": USAGE_TEMPERATURE,
    "option_usage_balance": 0.5,
    "option_usage_rule": "sinkhorn",
    "option_usage_states": "recent",
    "option_usage_sample": 6,
    "option_usage_window": 8,
}


@pytest.fixture(scope="module")
def recent():
    """A bandit setup with RECENT_KEYS, and its state with a buffer of 20 transitions: obs 0-19
    in arrival order (newest 19)."""
    setup = helpers.bandit_setup(helpers.tiny_config(**RECENT_KEYS))
    state = setup.init(jax.random.key(0))
    obs = jnp.arange(20.0)[:, None] * jnp.ones((1, state.buffer.data.obs.shape[-1]))
    data = state.buffer.data
    data = data._replace(obs=data.obs.at[:20].set(obs))
    buffer = state.buffer.replace(data=data, position=jnp.int32(20), size=jnp.int32(20))
    params = state.params.replace(option_bias=jnp.array([-0.3, 0.3]))
    return setup, state.replace(buffer=buffer, params=params)


@pytest.fixture(scope="module")
def recent_bias(recent):
    """`rollout.recent_usage_bias` of the `recent` setup, jitted once: (state, key) -> b."""
    setup, _ = recent
    return jax.jit(functools.partial(rollout.recent_usage_bias, agent=setup.agent, cfg=setup.cfg))


def test_recent_usage_bias_is_the_running_mean_of_the_current_values_potentials(
    recent, recent_bias
):
    """b <- 0.5 b + 0.5 g, g the potentials of the drawn states' Q_Omega / T on the networks in
    the state. HEADS' values give g = (-0.8, 0.8): b = (-0.3, 0.3) moves to (-0.55, 0.55) (the
    potentials of the biased logits would give (-0.4, 0.4)); with the critics' heads swapped
    the lead is option 1's, g = (0.8, -0.8), and b moves to (0.25, -0.25)."""
    setup, state = recent
    bias = state.params.option_bias
    np.testing.assert_allclose(bias, [-0.3, 0.3])

    def moved(heads):
        s = state.replace(params=_constant_values(state.params, heads))
        return recent_bias(s, jax.random.key(5))

    np.testing.assert_allclose(moved(HEADS), [-0.55, 0.55], atol=1e-5)
    np.testing.assert_allclose(moved(np.flip(HEADS, -1)), [0.25, -0.25], atol=1e-5)


def test_recent_usage_bias_reads_only_the_window(recent, recent_bias):
    """Obs older than the window hold NaN: any draw among them would make b NaN."""
    _, state = recent

    def finite_biases(nan_slots):
        obs = state.buffer.data.obs.at[:nan_slots].set(jnp.nan)
        data = state.buffer.data._replace(obs=obs)
        s = state.replace(buffer=state.buffer.replace(data=data))
        return [
            bool(np.all(np.isfinite(recent_bias(s, k))))
            for k in jax.random.split(jax.random.key(0), 20)
        ]

    assert all(finite_biases(12))
    # And the window's oldest slot (12) is one it does read.
    assert not all(finite_biases(13))


def test_a_window_beyond_the_buffer_draws_from_all_it_holds(recent, recent_bias):
    """A window of 10^6 on a 64-slot buffer holding 20 transitions: the same draw as a window of
    20, ages 0-19 back from the newest slot."""
    setup, state = recent
    wide = config.replace(setup.cfg, option_usage_window=10**6)
    config.validate(wide)

    def bias_of(cfg):
        return jax.jit(functools.partial(rollout.recent_usage_bias, agent=setup.agent, cfg=cfg))

    key = jax.random.key(7)
    got = bias_of(wide)(state, key)
    exact = bias_of(config.replace(setup.cfg, option_usage_window=20))(state, key)
    np.testing.assert_array_equal(got, exact)
    narrow = recent_bias(state, key)  # window 8
    assert not np.allclose(got, narrow)


def test_with_recent_states_acting_leaves_the_bias_to_the_buffer_step(recent):
    setup, state = recent
    step = jax.jit(
        functools.partial(rollout.env_step, agent=setup.agent, env=setup.env, cfg=setup.cfg)
    )
    acted, _, _ = step(state, jax.random.key(4), np.bool_(True))
    np.testing.assert_array_equal(acted.params.option_bias, state.params.option_bias)


@pytest.mark.parametrize(
    "overrides, bad",
    [
        ({"option_usage_rule": "dual"}, "option_usage_states=recent"),
        ({"option_usage_balance": 0.0}, "option_usage_states=recent"),
        ({"option_usage_sample": 0}, "option_usage_sample=0"),
        ({"option_usage_window": 0}, "option_usage_window=0: expected an integer >= 1"),
    ],
)
def test_recent_states_refuse_keys_that_cannot_hold(overrides, bad):
    valid = {
        "option_usage_balance": 0.1,
        "option_usage_rule": "sinkhorn",
        "option_usage_states": "recent",
        "option_usage_window": 10**6,  # beyond the tiny buffer: all of it
    }
    config.validate(helpers.tiny_config(**valid))
    with pytest.raises(config.ConfigError, match=bad):
        config.validate(helpers.tiny_config(**{**valid, **overrides}))


def test_a_training_iteration_sets_the_bias_from_the_recent_states():
    """Before learning starts acting leaves b and no update moves the networks: the iteration's
    b is the recent states' step on HEADS' values, (-0.3, 0.3) -> (-0.55, 0.55)."""
    setup = helpers.bandit_setup(helpers.tiny_config(**RECENT_KEYS, learning_starts=64))
    state = setup.init(jax.random.key(0))
    params = _constant_values(state.params, HEADS).replace(option_bias=jnp.array([-0.3, 0.3]))
    iteration = jax.jit(
        functools.partial(
            soc_algorithm.train_iteration, agent=setup.agent, env=setup.env, cfg=setup.cfg
        )
    )
    out, metrics = iteration(state.replace(params=params), jnp.int32(0))
    assert float(metrics["count/update"]) == 0.0
    np.testing.assert_allclose(out.params.option_bias, [-0.55, 0.55], atol=1e-5)


# --- Greedy evaluation: the mean action's values, with the usage bias. ---


def test_greedy_acting_chooses_by_the_mean_actions_values_with_the_bias(balanced):
    state = balanced.init(jax.random.key(0))
    obs = jax.random.normal(jax.random.key(1), (4, state.env.obs.shape[-1]))
    x = rollout._inputs(state.stats, obs, balanced.cfg)
    mu, _ = balanced.agent.policy.apply(state.params.policy, x)
    bias = jnp.array([0.7, -0.7])
    p = state.params.replace(option_bias=bias)
    q = jnp.min(
        targets.per_option_q(balanced.agent.critic.apply, p.critic, x, jnp.tanh(mu)), axis=0
    )
    need = jnp.array([True, True, True, False])
    prev = jnp.array([1, 1, 0, 1])
    option, action = rollout.greedy_act(
        p, state.stats, obs, prev, need, balanced.agent, balanced.cfg
    )
    temperature = balanced.cfg.algo_section.option_temperature
    expected = jnp.where(need, options.greedy_options(q, temperature, bias), prev)
    np.testing.assert_array_equal(option, expected)
    # The bias decides: without it the greedy choice differs at some state here.
    assert not np.array_equal(expected, jnp.where(need, options.greedy_options(q), prev))
    np.testing.assert_allclose(
        action,
        jnp.tanh(mu[jnp.arange(4), expected]),
        **tolerances.float32(ACTING_TERMS, 1.0),  # mu from another program, squashed
    )
