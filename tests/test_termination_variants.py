"""The termination-signal variants: whose beta is trained, the bias of the one-draw Q_Omega, and
the deliberation cost learned for a target option duration."""

import helpers
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from soc_jax import config as config_lib
from soc_jax.algos.soc import losses, targets, update, variants
from soc_jax.algos.soc.types import DeliberationState
from soc_jax.config import ConfigError, parse_overrides

B, K = 4, 3
TABLE = lambda p, s: p  # noqa: E731  beta itself is the parameter: termination_apply(p, s') = p


def _random_option_values(key):
    q_next = 3.0 * jax.random.normal(key, (B, K))
    pi_next, v_next = targets.option_distribution(q_next, 0.7)
    return q_next, pi_next, v_next


# --- termination_entropy: a Bernoulli entropy bonus on beta. ---


def _entropy_loss(logits, q_next, v_next, xi, tau):
    return losses.termination_loss(
        logits,
        lambda p, obs: jax.nn.sigmoid(p),
        None,
        None,
        jnp.zeros(q_next.shape[0]),
        q_next,
        v_next,
        xi,
        option_weights=jnp.full_like(q_next, 1.0 / q_next.shape[-1]),
        entropy=tau,
    )[0]


def test_termination_entropy_adds_tau_logit_beta_to_the_gradient():
    """d/dbeta of beta (A + xi) - tau H(beta) is A + xi + tau logit(beta): on the logit, beta
    (1 - beta) times that."""
    q_next, _, v_next = _random_option_values(jax.random.key(5))
    logits = jnp.array([[-3.0, 0.0, 2.0], [1.0, -1.0, 0.5], [0.0, 4.0, -2.0], [2.5, 0.2, -0.7]])
    xi, tau = 0.3, 0.8
    signal = (q_next - v_next[:, None] + xi + tau * logits) / (K * B)
    beta = jax.nn.sigmoid(logits)
    np.testing.assert_allclose(
        jax.grad(_entropy_loss)(logits, q_next, v_next, xi, tau),
        beta * (1 - beta) * signal,
        rtol=1e-4,
        atol=1e-7,
    )


def test_termination_entropy_settles_beta_at_the_sigmoid_of_minus_the_advantage():
    """Trained on a fixed table, beta settles at sigmoid(-(A + xi) / tau); without the bonus it
    goes to 0 where A + xi > 0 and to 1 where it is < 0."""
    q_next = jnp.stack([jnp.linspace(-2.0, 2.0, 9), jnp.linspace(1.0, -1.0, 9)], axis=-1)
    v_next, xi = jnp.zeros(9), 0.2  # no entry with A + xi = 0
    tx = optax.adam(0.05)

    def train(tau):
        def step(carry, _):
            logits, opt = carry
            g = jax.grad(_entropy_loss)(logits, q_next, v_next, xi, tau)
            updates, opt = tx.update(g, opt)
            return (optax.apply_updates(logits, updates), opt), None

        logits = jnp.zeros_like(q_next)
        return jax.nn.sigmoid(jax.lax.scan(step, (logits, tx.init(logits)), None, 3000)[0][0])

    np.testing.assert_allclose(train(0.5), jax.nn.sigmoid(-(q_next + xi) / 0.5), atol=2e-3)
    hard = train(0.0)
    assert bool(jnp.all(jnp.where(q_next + xi > 0, hard < 0.02, hard > 0.98)))


def test_termination_option_picks_whose_beta_is_trained():
    assigned = jnp.array([1, 1, 0, 0])
    pi_next = jax.nn.softmax(jnp.arange(B * K, dtype=jnp.float32).reshape(B, K) / 5.0)

    def targets_of(mode):
        cfg = config_lib.replace(helpers.tiny_config(), termination_option=mode)
        return variants.from_section(cfg.algo_section, True).termination_targets(assigned, pi_next)

    trained, weights = targets_of("assigned")
    np.testing.assert_array_equal(trained, assigned)
    assert weights is None
    trained, weights = targets_of("uniform")
    assert trained is None
    np.testing.assert_array_equal(weights, jnp.full((B, K), 1.0 / K))


def test_uniform_weights_raise_an_unlikely_worse_options_beta():
    # Option 2 is 4 behind the others at every s', so pi_Omega (T = 0.5) almost never picks it
    # there: pi_2 = e^-8 / (2 + e^-8), about 1.7e-4. With uniform weights its gradient is still
    # its advantage / (K B), as for every other option.
    q_next = jnp.tile(jnp.array([[1.0, 1.0, -3.0]]), (B, 1))
    pi_next, v_next = targets.option_distribution(q_next, 0.5)
    terminal = jnp.zeros(B)
    beta = jnp.full((B, K), 0.5)

    def grad_with(weights):
        return jax.grad(
            lambda b: losses.termination_loss(
                b,
                TABLE,
                jnp.zeros((B, 2)),
                None,
                terminal,
                q_next,
                v_next,
                0.0,
                option_weights=weights,
            )[0]
        )(beta)

    advantage = q_next - v_next[:, None]
    uniform = grad_with(jnp.full((B, K), 1.0 / K))
    np.testing.assert_allclose(uniform, advantage / (K * B), rtol=1e-5, atol=1e-9)
    assert float(jnp.min(-uniform[:, 2])) > 0.3  # descent raises beta_2, by about 4 / (K B)


def test_termination_metrics_skip_terminal_tuples():
    q_next = jnp.array([[1.0, 0.0, 0.0]] * B)
    v_next = jnp.zeros(B)
    terminal = jnp.array([0.0, 0.0, 0.0, 1.0])
    beta = jnp.array([[0.2, 0, 0], [0.4, 0, 0], [0.6, 0, 0], [0.99, 0, 0]])
    option = jnp.zeros(B, jnp.int32)
    q_next = q_next.at[3, 0].set(-100.0)  # a terminal tuple's advantage must not count
    _, m = losses.termination_loss(
        beta, TABLE, jnp.zeros((B, 2)), option, terminal, q_next, v_next, 0.0
    )
    np.testing.assert_allclose(m["termination/beta"], 0.4, rtol=1e-6)
    np.testing.assert_allclose(m["termination/advantage"], 1.0, rtol=1e-6)


# --- The one-draw estimate of V_Omega and its optimism. ---


# States of the statistical check of the estimate; one size, so that its eager ops share their
# compiled shapes.
NOISY_STATES = 200_000


def _noisy_table_estimates(sigma, temperature, n, key):
    """V_Omega estimates on a table whose true option values are all 0, with per-draw noise sigma.

    The policy is N(0, s^2) with s small, so a = tanh(s eps) ~ s eps; the critic returns
    (sigma / s) a[0] for each option's own action: Q_Omega(s, w) = sigma eps_w + O(s^2)."""
    s = 1e-3

    def policy_apply(_, obs):
        shape = obs.shape[:-1] + (K, 1)
        return jnp.zeros(shape), jnp.full(shape, np.log(s))

    def critic_apply(_, obs, actions):  # obs [B, K, O], actions [B, K, 1] -> [2, B, K, K]
        q = jnp.broadcast_to(sigma / s * actions, actions.shape[:-1] + (K,))
        return jnp.stack([q, q])

    no_alpha = jnp.full((K,), -80.0)  # alpha = e^-80: the entropy term vanishes
    _, _, v = targets.option_values(
        policy_apply, critic_apply, None, None, no_alpha, jnp.zeros((n, 1)), key, temperature
    )
    return v


@pytest.mark.parametrize("sigma,temperature", [(0.1, 1.0), (0.2, 2.0)])
def test_the_one_draw_value_is_biased_upward_as_theory_says(sigma, temperature):
    """E V_Omega = E sum_w softmax(sigma eps / T)_w sigma eps_w ~ (1 - 1/K) sigma^2 / T to first
    order in sigma / T, where every true option value is 0."""
    n = NOISY_STATES
    v = _noisy_table_estimates(sigma, temperature, n, jax.random.key(2))
    theory = (1.0 - 1.0 / K) * sigma**2 / temperature
    np.testing.assert_allclose(float(jnp.mean(v)), theory, rtol=0.1)


def test_option_values_of_a_deterministic_policy():
    """With std e^-30 every draw is the mean action: Q_Omega = tanh(mu) = (0, 0.4621, -0.7616)
    at T = 0.5, pi_Omega = softmax(Q_Omega / T) = (0.2675, 0.6741, 0.0583) and V_Omega = 0.2671."""
    mu, log_std = jnp.array([0.0, 0.5, -1.0]), jnp.full(K, -30.0)

    def policy_apply(_, obs):
        shape = obs.shape[:-1] + (K, 1)
        return jnp.broadcast_to(mu[:, None], shape), jnp.broadcast_to(log_std[:, None], shape)

    def critic_apply(_, obs, actions):  # option w's value of its action a is a
        q = jnp.broadcast_to(actions, actions.shape[:-1] + (K,))
        return jnp.stack([q, q])

    args = (policy_apply, critic_apply, None, None, jnp.full((K,), -80.0), jnp.zeros((B, 1)))
    q, pi, v = targets.option_values(*args, jax.random.key(4), 0.5)
    np.testing.assert_allclose(q, np.tile([0.0, 0.46211716, -0.76159416], (B, 1)), atol=1e-6)
    np.testing.assert_allclose(pi, np.tile([0.26753, 0.67415, 0.05832], (B, 1)), atol=1e-4)
    np.testing.assert_allclose(v, np.full(B, 0.26712), atol=1e-4)


# --- termination_advantage=adjusted: the advantage on the values pi_Omega chooses by. ---


def test_adjusted_advantage_removes_a_lead_that_the_bias_cancels():
    """Option 0 leads by 1.5 (3 temperatures at T = 0.5) and b = (-1.5, 1.5) cancels it: pi_Omega
    is uniform, V_Omega = 0.75, the raw advantages are +-0.75 (option 0 would never end, option
    1 always), the adjusted ones 0 for both."""
    q = jnp.array([[1.5, 0.0]])
    bias, t = jnp.array([-1.5, 1.5]), 0.5
    pi, v = targets.option_distribution(q, t, bias)
    np.testing.assert_allclose(pi, [[0.5, 0.5]], rtol=1e-6)
    np.testing.assert_allclose(q - v[:, None], [[0.75, -0.75]], rtol=1e-6)
    q_adj, v_adj = targets.chosen_by_values(q, v, pi, bias, t)
    np.testing.assert_allclose(q_adj - v_adj[:, None], [[0.0, 0.0]], atol=1e-6)


def test_adjusted_advantage_keeps_the_pi_weighted_sum_of_the_raw_one():
    """The adjusted advantages' pi-weighted sum equals the raw ones' (0, as V_Omega is pi_Omega's
    mean of Q_Omega), so the bias keeps the raw advantage's centring, while the adjusted values
    differ from the raw ones."""
    k1, k2 = jax.random.split(jax.random.key(4))
    q, bias = jax.random.normal(k1, (B, K)), jax.random.normal(k2, (K,))
    pi, v = targets.option_distribution(q, 0.7, bias)
    q_adj, v_adj = targets.chosen_by_values(q, v, pi, bias, 0.7)
    np.testing.assert_allclose(jnp.sum(pi * (q_adj - v_adj[:, None]), -1), 0.0, atol=1e-5)
    np.testing.assert_allclose(jnp.sum(pi * (q - v[:, None]), -1), 0.0, atol=1e-5)
    assert not np.allclose(q_adj - v_adj[:, None], q - v[:, None], atol=1e-3)


@pytest.fixture(scope="module")
def biased_setups():
    base = dict(option_usage_balance=0.1, option_usage_rule="dual", termination_option="uniform")
    return {
        mode: helpers.bandit_setup(helpers.tiny_config(termination_advantage=mode, **base))
        for mode in ("raw", "adjusted")
    }


def test_update_trains_beta_on_the_adjusted_advantage_only_where_asked(biased_setups):
    state = biased_setups["raw"].init(jax.random.key(0))
    batch = helpers.random_bandit_batch(jax.random.key(1), helpers.TINY["batch_size"], 2)
    batch = batch._replace(terminal=jnp.zeros(4))

    def advantage(mode, bias):
        s = state.replace(params=state.params.replace(option_bias=bias))
        return float(biased_setups[mode].update(s, batch)[1]["termination/advantage"])

    zero = jnp.zeros(2)
    np.testing.assert_allclose(advantage("adjusted", zero), advantage("raw", zero), rtol=1e-6)
    bias = jnp.array([-2.0, 2.0])
    assert abs(advantage("adjusted", bias) - advantage("raw", bias)) > 1e-3


def test_runs_without_the_new_features_keep_their_checkpoint_layout():
    plain = helpers.bandit_setup(helpers.tiny_config()).init(jax.random.key(0))
    assert plain.deliberation is None
    assert plain.params.option_bias is None


# --- target_option_duration: xi learned by dual ascent. ---


def _dual_ascent_on_a_table(q_next, running, trained, pi_next, cfg, delib, steps):
    """Termination heads beta(s) = sigmoid(logits[s]) on a fixed advantage table (V = 0),
    trained by the termination loss while xi follows the beta of the option `running` [n] at
    each state. Returns the final deliberation state and each option's mean beta over the
    states that run it, per step [steps, K]."""
    n, k = q_next.shape
    terminal = jnp.zeros(n)
    apply = lambda logits, s: jax.nn.sigmoid(logits)  # noqa: E731
    tx = optax.adam(0.05)
    members = jax.nn.one_hot(running, k)

    def step(carry, _):
        logits, opt, delib = carry
        (_, m), g = jax.value_and_grad(losses.termination_loss, has_aux=True)(
            logits,
            apply,
            None,
            trained,
            terminal,
            q_next,
            jnp.zeros(n),
            delib.xi,
            False,
            pi_next,
            update._advantage_scale(delib),
        )
        updates, opt = tx.update(g, opt)
        beta_w = jnp.take_along_axis(m["termination/beta_all"], running[:, None], axis=1)[:, 0]
        delib = update.observe_acting_beta(delib, beta_w, terminal == 0, running)
        delib = update.deliberation_step(delib, m["termination/advantage_sq"], cfg)
        mean_beta = members.T @ beta_w / jnp.maximum(jnp.sum(members, axis=0), 1.0)
        return (optax.apply_updates(logits, updates), opt, delib), mean_beta

    logits = jnp.zeros((n, k))
    (_, _, delib), mean_beta = jax.lax.scan(step, (logits, tx.init(logits), delib), None, steps)
    return delib, mean_beta


def test_learned_xi_settles_where_mean_beta_is_one_over_d():
    n, d = 64, 4.0
    cfg = config_lib.replace(helpers.tiny_config(), target_option_duration=d, deliberation_lr=0.01)
    # A fixed advantage table: option 0 runs everywhere, its advantages spread over [-1, 1].
    q_next = jnp.stack([jnp.linspace(-1.0, 1.0, n), jnp.zeros(n)], axis=-1)
    executed = jnp.zeros(n, jnp.int32)
    delib = _deliberation(xi=0.0, adv_weight=0.0, acting_weight=0.0)
    delib, mean_beta = _dual_ascent_on_a_table(q_next, executed, executed, None, cfg, delib, 6000)
    mean_beta = mean_beta[:, 0]
    np.testing.assert_allclose(float(jnp.mean(mean_beta[-1000:])), 1.0 / d, atol=0.03)
    # The advantage scale is the table's RMS, sqrt(mean(linspace^2)) ~ 0.59; xi, in units of it,
    # sits where a quarter of the table's normalised advantages lie below -xi.
    rms = float(jnp.sqrt(jnp.mean(q_next[:, 0] ** 2)))
    np.testing.assert_allclose(float(update._advantage_scale(delib)), rms, rtol=0.02)
    boundary = float(jnp.quantile(q_next[:, 0], 1.0 / d)) / rms
    np.testing.assert_allclose(-float(delib.xi), boundary, atol=0.15)


def _deliberation(xi=0.0, adv_weight=1.0, acting_beta=0.0, acting_weight=1.0):
    return DeliberationState(
        xi=jnp.asarray(xi),
        adv_sq=jnp.asarray(adv_weight),
        adv_weight=jnp.asarray(adv_weight),
        acting_beta=jnp.asarray(acting_beta),
        acting_weight=jnp.asarray(acting_weight),
    )


def test_xi_never_goes_negative():
    cfg = config_lib.replace(helpers.tiny_config(), target_option_duration=2.0)
    # The acting options never end: xi falls by lr * 1/D = 5e-4 > 1e-4, and stops at 0.
    out = update.deliberation_step(_deliberation(xi=1e-4, acting_beta=0.0), 1.0, cfg)
    assert float(out.xi) == 0.0


def test_xi_follows_the_acting_options_beta_not_the_replay_batch():
    cfg = config_lib.replace(helpers.tiny_config(), target_option_duration=5.0)
    # Running mean 0.06 / 0.2 = 0.3 > 1/5: xi rises by lr * 0.1; nothing seen yet: no step.
    out = update.deliberation_step(_deliberation(acting_beta=0.06, acting_weight=0.2), 1.0, cfg)
    np.testing.assert_allclose(float(out.xi), cfg.algo_section.deliberation_lr * 0.1, rtol=1e-5)
    unseen = update.deliberation_step(_deliberation(acting_weight=0.0), 1.0, cfg)
    assert float(unseen.xi) == 0.0


def test_observe_acting_beta_hand_computed():
    d = _deliberation(acting_weight=0.0)
    # Live envs 0 and 1 (beta 0.2, 0.4); env 2's episode ended at s', its beta does not count.
    d = update.observe_acting_beta(d, jnp.array([0.2, 0.4, 0.9]), jnp.array([True, True, False]))
    rate = update.ACTING_EMA
    np.testing.assert_allclose([d.acting_beta, d.acting_weight], [rate * 0.3, rate], rtol=1e-6)
    # A step with no live env leaves the mean as it was.
    same = update.observe_acting_beta(d, jnp.array([0.7, 0.7, 0.7]), jnp.zeros(3, bool))
    np.testing.assert_allclose([same.acting_beta, same.acting_weight], [rate * 0.3, rate])


def test_observe_acting_beta_per_option_hand_computed():
    d = _deliberation(acting_beta=jnp.zeros(3), acting_weight=jnp.zeros(3))
    # Envs run options 0, 0, 2, 1; env 3's episode ended at s', so 3 envs are live. Option 0
    # has 2/3 of them and mean beta (0.2 + 0.4) / 2, option 2 has 1/3 and 0.5, option 1 none.
    d = update.observe_acting_beta(
        d,
        jnp.array([0.2, 0.4, 0.5, 0.9]),
        jnp.array([True, True, True, False]),
        jnp.array([0, 0, 2, 1]),
    )
    rate = update.ACTING_EMA
    np.testing.assert_allclose(d.acting_weight, [rate * 2 / 3, 0.0, rate / 3], rtol=1e-6)
    np.testing.assert_allclose(d.acting_beta, [rate * 0.2, 0.0, rate * 0.5 / 3], rtol=1e-6)
    np.testing.assert_allclose(
        np.asarray(update.acting_mean_beta(d))[[0, 2]], [0.3, 0.5], rtol=1e-5
    )
    # A step where only option 2 runs: option 0's weight fades, its mean stays.
    d = update.observe_acting_beta(d, jnp.array([0.5]), jnp.array([True]), jnp.array([2]))
    np.testing.assert_allclose(d.acting_weight[0], (1 - rate) * rate * 2 / 3, rtol=1e-6)
    np.testing.assert_allclose(
        np.asarray(update.acting_mean_beta(d))[[0, 2]], [0.3, 0.5], rtol=1e-5
    )


def test_per_option_xi_may_turn_into_a_bonus_and_stops_where_the_option_stops_running():
    cfg = config_lib.replace(
        helpers.tiny_config(), target_option_duration=2.0, option_duration_scope="each"
    )
    lr = cfg.algo_section.deliberation_lr
    # Equal shares (K * share = 1): option 0 never ends (its xi falls below 0, a bonus for
    # ending); option 1 always ends (its xi, the cost of ending, rises).
    d = _deliberation(
        xi=jnp.zeros(2), acting_beta=jnp.array([0.0, 0.5]), acting_weight=jnp.full(2, 0.5)
    )
    out = update.deliberation_step(d, 1.0, cfg)
    np.testing.assert_allclose(out.xi, [-0.5 * lr, 0.5 * lr], rtol=1e-6)
    # Option 1 ran last with beta 1 but has faded to a share of 1e-4: its xi barely moves,
    # while option 0, running everywhere, moves at K times its share.
    d = _deliberation(
        xi=jnp.zeros(2),
        acting_beta=jnp.array([0.0, 1e-4]),
        acting_weight=jnp.array([1.0, 1e-4]),
    )
    out = update.deliberation_step(d, 1.0, cfg)
    np.testing.assert_allclose(out.xi, [-2 * 0.5 * lr, 2 * 1e-4 * 0.5 * lr], rtol=1e-5)


def test_per_option_xi_gives_every_option_the_target_duration():
    """Option 0 leads V_Omega at every state of the table and option 1 trails it: with one
    shared xi option 0 would run long and option 1 end early. One xi per option brings both
    mean betas to 1/D: option 1's xi a cost of ending, option 0's a bonus."""
    n, d = 128, 4.0
    cfg = config_lib.replace(
        helpers.tiny_config(),
        target_option_duration=d,
        deliberation_lr=0.002,
        option_duration_scope="each",
    )
    spread = jnp.linspace(-1.0, 1.0, n)
    q_next = jnp.stack([spread + 1.0, spread - 1.0], axis=-1)
    running = jnp.arange(n) % 2  # half the states run each option
    delib = _deliberation(
        xi=jnp.zeros(2), adv_weight=0.0, acting_beta=jnp.zeros(2), acting_weight=jnp.zeros(2)
    )
    pi_next = jnp.full((n, 2), 0.5)
    delib, mean_beta = _dual_ascent_on_a_table(q_next, running, None, pi_next, cfg, delib, 20000)
    np.testing.assert_allclose(np.mean(mean_beta[-4000:], axis=0), [1.0 / d] * 2, atol=0.02)
    # Each xi, in units of the advantage scale, sits where a quarter of its option's
    # advantages lie below -xi: option 0's all lie in [0, 2] (a bonus, -0.5 / scale), option
    # 1's in [-2, 0] (a cost, 1.5 / scale).
    scale = float(update._advantage_scale(delib))
    np.testing.assert_allclose(delib.xi, [-0.5 / scale, 1.5 / scale], atol=0.1)


def test_learned_xi_lives_in_the_state_and_the_metrics():
    setup = helpers.bandit_setup(helpers.tiny_config(target_option_duration=5.0))
    state = setup.init(jax.random.key(0))
    assert float(state.deliberation.xi) == 0.0
    assert float(state.deliberation.acting_weight) == 0.0
    # As after env steps whose acting options had beta 0.5 > 1/5: xi rises by lr * 0.3.
    state = state.replace(deliberation=_deliberation(adv_weight=0.0, acting_beta=0.5))
    batch = helpers.random_bandit_batch(jax.random.key(1), helpers.TINY["batch_size"], 2)
    new, metrics = setup.update(state, batch._replace(terminal=jnp.zeros(4)))
    np.testing.assert_allclose(
        float(new.deliberation.xi), setup.cfg.algo_section.deliberation_lr * 0.3, rtol=1e-5
    )
    np.testing.assert_allclose(metrics["termination/acting_beta"], 0.5)
    np.testing.assert_allclose(metrics["termination/xi"], state.deliberation.xi)
    assert float(new.deliberation.adv_weight) > 0.0


def test_per_option_xi_lives_in_the_state_and_the_metrics():
    setup = helpers.bandit_setup(
        helpers.tiny_config(target_option_duration=5.0, option_duration_scope="each")
    )
    state = setup.init(jax.random.key(0))
    assert state.deliberation.xi.shape == (2,)
    # As after env steps where option 0 ended with beta 0.5 and option 1 with 0.1 (< 1/5).
    state = state.replace(
        deliberation=_deliberation(
            xi=jnp.zeros(2),
            adv_weight=0.0,
            acting_beta=jnp.array([0.25, 0.05]),
            acting_weight=jnp.full(2, 0.5),
        )
    )
    batch = helpers.random_bandit_batch(jax.random.key(1), helpers.TINY["batch_size"], 2)
    new, metrics = setup.update(state, batch._replace(terminal=jnp.zeros(4)))
    lr = setup.cfg.algo_section.deliberation_lr
    np.testing.assert_allclose(new.deliberation.xi, [lr * 0.3, -lr * 0.1], rtol=1e-5)
    np.testing.assert_allclose(metrics["termination/acting_beta"], 0.3, rtol=1e-6)
    np.testing.assert_allclose(metrics["termination/acting_beta_max"], 0.5, rtol=1e-6)
    np.testing.assert_allclose(metrics["termination/acting_beta_min"], 0.1, rtol=1e-6)
    assert float(metrics["termination/xi_max"]) == float(metrics["termination/xi_min"]) == 0.0


@pytest.mark.parametrize(
    "arg,message",
    [
        ("termination_option=some", "termination_option='some'.*assigned, uniform"),
        ("termination_option=all", "termination_option='all'.*assigned, uniform"),
        ("option_value_estimator=double", "unknown key 'option_value_estimator'"),
        ("target_option_duration=0.5", "target_option_duration=0.5"),
        ("target_option_duration=-3", "target_option_duration=-3"),
        ("option_duration_scope=some", "option_duration_scope='some'.*all, each"),
        ("option_usage_rule=ema", "option_usage_rule='ema'.*dual, sinkhorn$"),
        ("termination_advantage=biased", "termination_advantage='biased'.*raw, adjusted"),
        ("termination_entropy=-1", "termination_entropy=-1"),
        ("termination_advantage=adjusted", "termination_advantage=adjusted.*option_usage_balance"),
        ("option_duration_rate=share", "unknown key 'option_duration_rate'"),
        ("termination_gradient=vanilla", "unknown key 'termination_gradient'"),
        ("option_usage_states=old", "option_usage_states='old'.*envs, recent"),
        ("greedy_option_values=soft", "unknown key 'greedy_option_values'"),
        ("target_option_entropy=0.25", "unknown key 'target_option_entropy'"),
    ],
)
def test_bad_variant_values_are_named(arg, message):
    with pytest.raises(ConfigError, match=message):
        parse_overrides(["option_defaults=paper", arg])  # the set that turns nothing on


@pytest.mark.parametrize("scope", ["all", "each"])
def test_env_steps_fold_the_acting_options_beta_into_the_deliberation_state(scope):
    import functools

    import envs
    from soc_jax import algorithm, config
    from soc_jax.algos.soc import algorithm as soc_algorithm
    from soc_jax.algos.soc import rollout

    cfg, _ = config.parse_overrides(
        [
            "env=chain",
            "num_options=3",
            "num_seeds=1",
            "target_option_duration=5",
            f"option_duration_scope={scope}",
        ]
    )
    env = envs.make_env("chain", num_envs=cfg.num_envs, episode_length=cfg.episode_length)
    algo = soc_algorithm.make_soc(cfg, env, env)
    state = jax.tree.map(lambda x: x[0], algo.init(algorithm.seed_keys(cfg)))
    step = jax.jit(functools.partial(rollout.env_step, agent=algo.agent, env=env, cfg=cfg))
    new, transition, _ = step(state, jax.random.key(1), np.bool_(True))
    beta = rollout.termination_probs(
        state.params, state.stats, transition.next_obs, algo.agent, cfg
    )
    option = np.asarray(transition.option)
    beta_w = np.take_along_axis(np.asarray(beta), option[:, None], 1)[:, 0]
    live = ~np.asarray((transition.terminal + transition.truncated) > 0)
    assert live.any()
    d = new.deliberation
    if scope == "all":
        np.testing.assert_allclose(float(d.acting_weight), update.ACTING_EMA, rtol=1e-6)
        np.testing.assert_allclose(
            float(d.acting_beta / d.acting_weight), beta_w[live].mean(), rtol=1e-5
        )
        return
    assert d.xi.shape == d.acting_beta.shape == (3,)
    for w in range(3):
        runs = live & (option == w)
        share = runs.sum() / live.sum()
        np.testing.assert_allclose(
            float(d.acting_weight[w]), update.ACTING_EMA * share, rtol=1e-6, atol=1e-9
        )
        if runs.any():
            np.testing.assert_allclose(
                float(d.acting_beta[w] / d.acting_weight[w]), beta_w[runs].mean(), rtol=1e-5
            )
