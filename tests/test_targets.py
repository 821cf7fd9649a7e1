"""Option values, the value on arrival and the soft option target (targets.py).

Stub apply functions fix Q, pi and beta exactly, so every expected number is worked out by hand.
The hand-built batch: B = 4, K = 2, A = 1, gamma = 0.9, option_temperature = 1 / ln 3, so that a
Q gap of 1 between the two options gives pi_Omega = (3/4, 1/4).
"""

import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import tolerances
from absl.testing import absltest

from soc_jax.algos.soc import targets

B, K, A, O = 4, 2, 1, 3
GAMMA = 0.9
TEMPERATURE = 1.0 / math.log(3.0)
NO_ALPHA = jnp.full((K,), -jnp.inf)  # alpha = exp(-inf) = 0: Q_Omega is the plain min-Q

# min_i Q_i(s', a_w)[w] of each row, and the option-value table it implies:
#   row 0: Q = [1, 0] -> pi = [3/4, 1/4] (1/T = ln 3), V = 3/4 * 1 = 0.75
#   row 1: Q = [0, 1] -> pi = [1/4, 3/4],            V = 3/4 * 1 = 0.75
#   row 2: Q = [2, 0] -> pi = [9/10, 1/10] (e^{2 ln 3} = 9), V = 9/10 * 2 = 1.8
#   row 3: Q = [1, 0] -> pi = [3/4, 1/4],            V = 0.75
Q_MIN = jnp.array([[1.0, 0.0], [0.0, 1.0], [2.0, 0.0], [1.0, 0.0]])  # [B, K]
PI = jnp.array([[0.75, 0.25], [0.25, 0.75], [0.9, 0.1], [0.75, 0.25]])  # [B, K]
V = jnp.array([0.75, 0.75, 1.8, 0.75])  # [B]
# Each member is above the min somewhere, so a max (or a single member) would give other numbers.
Q_MEMBERS = jnp.stack(
    [
        Q_MIN + jnp.array([[0.0, 5.0], [5.0, 0.0], [0.0, 1.0], [0.0, 0.0]]),
        Q_MIN + jnp.array([[3.0, 0.0], [0.0, 3.0], [1.0, 0.0], [0.0, 0.0]]),
    ]
)  # [2, B, K]

# The batch. beta(s') rows: [1, 0] (head 0 arrives in V, head 1 keeps Q), [0.5, 0], [0, 1] and
# [0.3, 0.6]. Row 2 is truncated (time limit) but not terminal, row 3 is terminal.
BETA = jnp.array([[1.0, 0.0], [0.5, 0.0], [0.0, 1.0], [0.3, 0.6]])  # [B, K]
REWARD = jnp.array([1.0, -1.0, 0.5, 2.0])  # [B]
TERMINAL = jnp.array([0.0, 0.0, 0.0, 1.0])  # [B]
TRUNCATED = jnp.array([0.0, 0.0, 1.0, 0.0])  # [B], deliberately not an argument of the target
# U = (1 - beta) Q + beta V:
#   row 0: [0 * 1 + 1 * 0.75, 1 * 0 + 0 * 0.75] = [0.75, 0]
#   row 1: [0.5 * 0 + 0.5 * 0.75, 1 * 1] = [0.375, 1]
#   row 2: [1 * 2, 0 * 0 + 1 * 1.8] = [2, 1.8]
#   row 3: [0.7 * 1 + 0.3 * 0.75, 0.4 * 0 + 0.6 * 0.75] = [0.925, 0.45]
U = jnp.array([[0.75, 0.0], [0.375, 1.0], [2.0, 1.8], [0.925, 0.45]])  # [B, K]
# y = r + gamma (1 - terminal) U:
#   row 0: [1 + 0.9 * 0.75, 1 + 0.9 * 0] = [1.675, 1]
#   row 1: [-1 + 0.9 * 0.375, -1 + 0.9 * 1] = [-0.6625, -0.1]
#   row 2: [0.5 + 0.9 * 2, 0.5 + 0.9 * 1.8] = [2.3, 2.12]   (truncated: still bootstraps)
#   row 3: [2, 2]                                            (terminal: r only)
Y = jnp.array([[1.675, 1.0], [-0.6625, -0.1], [2.3, 2.12], [2.0, 2.0]])  # [B, K]


def _q_all() -> jax.Array:
    """Q_i(s', a_j)[w] as [2, B, K (action of option j), K (head w)]: only j = w may be read."""
    off_diagonal = 100.0 * (1.0 - jnp.eye(K))  # a wrong pairing of action and head shows up
    return Q_MEMBERS[:, :, :, None] * jnp.eye(K) + off_diagonal


def _stub_critic(params, obs, actions):
    """The target critic: ignores its params, checks what per_option_q feeds it."""
    del params
    chex.assert_shape(obs, (B, K, O))  # s' repeated once per option
    chex.assert_shape(actions, (B, K, A))  # one sampled action per option
    return _q_all()


def _stub_policy(params, obs):
    """mu [B, K, A] = params["mu"], log_std = params["log_std"], whatever the obs."""
    shape = obs.shape[:1] + (K, A)
    return jnp.broadcast_to(params["mu"], shape), jnp.broadcast_to(params["log_std"], shape)


ZERO_POLICY = {"mu": jnp.zeros((K, A)), "log_std": jnp.zeros((K, A))}


def _reference_log_prob(key, mu, log_std):
    """log pi(tanh(u)) for u = mu + std * eps, eps = normal(key): written out independently."""
    std = jnp.exp(log_std)
    pre_tanh = mu + std * jax.random.normal(key, mu.shape)
    log_normal = jax.scipy.stats.norm.logpdf(pre_tanh, mu, std)
    return jnp.sum(log_normal - jnp.log1p(-(jnp.tanh(pre_tanh) ** 2)), axis=-1)


class OptionValuesTest(chex.TestCase):
    @chex.variants(with_jit=True, without_jit=True)
    def test_hand_computed_without_entropy(self):
        option_values = self.variant(
            lambda log_alpha, key: targets.option_values(
                _stub_policy,
                _stub_critic,
                ZERO_POLICY,
                None,
                log_alpha,
                jnp.zeros((B, O)),
                key,
                TEMPERATURE,
            )
        )
        q_omega, pi_omega, v_omega = option_values(NO_ALPHA, jax.random.key(0))
        chex.assert_shape([q_omega, pi_omega], (B, K))
        chex.assert_shape(v_omega, (B,))
        np.testing.assert_allclose(q_omega, Q_MIN, atol=1e-6)  # min over members, diagonal only
        np.testing.assert_allclose(pi_omega, PI, atol=1e-6)
        np.testing.assert_allclose(v_omega, V, atol=1e-6)
        np.testing.assert_allclose(jnp.sum(pi_omega, axis=-1), jnp.ones(B), atol=1e-6)

    @chex.variants(with_jit=True, without_jit=True)
    def test_entropy_term_against_reference(self):
        # Q_Omega(s, w) = min_i Q_i(s, a_w)[w] - alpha_w log pi(a_w | s, w), alpha = [0.5, 2].
        policy = {"mu": jnp.array([[0.3], [-0.6]]), "log_std": jnp.array([[-0.5], [0.2]])}
        log_alpha = jnp.log(jnp.array([0.5, 2.0]))
        key = jax.random.key(1)
        option_values = self.variant(
            lambda p, la, k: targets.option_values(
                _stub_policy, _stub_critic, p, None, la, jnp.zeros((B, O)), k, TEMPERATURE
            )
        )
        q_omega, pi_omega, v_omega = option_values(policy, log_alpha, key)
        mu, log_std = _stub_policy(policy, jnp.zeros((B, O)))
        log_prob = _reference_log_prob(key, mu, log_std)  # [B, K]
        expected_q = Q_MIN - jnp.array([0.5, 2.0]) * log_prob
        # The package's log-prob against the reference's (a few ops per A = 1 entry), scaled by
        # alpha <= 2 and offset by Q; the softmax and the value then sum over K.
        terms = 8 + K
        np.testing.assert_allclose(q_omega, expected_q, **tolerances.float32(terms, expected_q))
        expected_pi = jax.nn.softmax(expected_q / TEMPERATURE, axis=-1)
        scale = expected_q / TEMPERATURE  # the softmax's error is relative to its logits'
        np.testing.assert_allclose(pi_omega, expected_pi, **tolerances.float32(terms, scale))
        np.testing.assert_allclose(
            v_omega,
            jnp.sum(expected_pi * expected_q, -1),
            **tolerances.float32(2 * terms, expected_q),
        )
        self.assertTrue(np.all(np.isfinite(q_omega)))

    def test_per_option_q_takes_each_options_own_action(self):
        q = targets.per_option_q(_stub_critic, None, jnp.zeros((B, O)), jnp.zeros((B, K, A)))
        chex.assert_shape(q, (2, B, K))
        np.testing.assert_array_equal(q, Q_MEMBERS)  # the diagonal: head w at option w's action


class SoftOptionTargetTest(chex.TestCase):
    @chex.variants(with_jit=True, without_jit=True)
    def test_hand_computed_batch(self):
        @self.variant
        def target_of(beta, q_omega, v_omega, reward, terminal):
            u_next = targets.arrival_value(beta, q_omega, v_omega)
            return u_next, targets.soft_option_target(reward, terminal, GAMMA, u_next)

        u_next, y = target_of(BETA, Q_MIN, V, REWARD, TERMINAL)
        chex.assert_shape([u_next, y], (B, K))
        np.testing.assert_allclose(u_next, U, atol=1e-6)
        np.testing.assert_allclose(y, Y, atol=1e-6)
        # The four cases, read off the same numbers:
        np.testing.assert_allclose(y[0, 0], REWARD[0] + GAMMA * V[0], atol=1e-6)  # beta = 1
        np.testing.assert_allclose(y[0, 1], REWARD[0] + GAMMA * Q_MIN[0, 1], atol=1e-6)  # beta 0
        np.testing.assert_allclose(y[1, 1], REWARD[1] + GAMMA * Q_MIN[1, 1], atol=1e-6)  # beta 0
        np.testing.assert_allclose(y[3], jnp.full(K, REWARD[3]), atol=1e-6)  # terminal: r
        self.assertEqual(float(TRUNCATED[2]), 1.0)
        np.testing.assert_allclose(y[2], REWARD[2] + GAMMA * U[2], atol=1e-6)  # truncated

    @chex.variants(with_jit=True, without_jit=True)
    def test_from_stub_networks(self):
        # The whole chain: stub policy and target critic -> Q_Omega, V_Omega -> U -> y.
        @self.variant
        def target_of(key):
            q_omega, _, v_omega = targets.option_values(
                _stub_policy,
                _stub_critic,
                ZERO_POLICY,
                None,
                NO_ALPHA,
                jnp.zeros((B, O)),
                key,
                TEMPERATURE,
            )
            u_next = targets.arrival_value(BETA, q_omega, v_omega)
            return targets.soft_option_target(REWARD, TERMINAL, GAMMA, u_next)

        np.testing.assert_allclose(target_of(jax.random.key(2)), Y, atol=1e-6)

    def test_limiting_cases_on_random_values(self):
        k_q, k_v, k_r = jax.random.split(jax.random.key(3), 3)
        q_omega = jax.random.normal(k_q, (B, K))
        v_omega = jax.random.normal(k_v, (B,))
        reward = jax.random.normal(k_r, (B,))
        live, dead = jnp.zeros(B), jnp.ones(B)

        def y(beta, terminal):
            u_next = targets.arrival_value(beta, q_omega, v_omega)
            return targets.soft_option_target(reward, terminal, GAMMA, u_next)

        ones, zeros = jnp.ones((B, K)), jnp.zeros((B, K))
        expected_v = reward[:, None] + GAMMA * v_omega[:, None] * ones
        # r + gamma u in two programs (one may fuse it into a multiply-add): two terms of the
        # inputs' size, which can cancel, so the tolerance is absolute.
        tol = tolerances.float32(4, jnp.concatenate([reward, q_omega.ravel(), v_omega]))
        np.testing.assert_allclose(y(ones, live), expected_v, **tol)
        np.testing.assert_allclose(y(zeros, live), reward[:, None] + GAMMA * q_omega, **tol)
        np.testing.assert_allclose(y(0.5 * ones, dead), reward[:, None] * ones, **tol)

    def test_no_gradient_flows_into_the_target(self):
        def total(reward, u_next):
            return jnp.sum(targets.soft_option_target(reward, TERMINAL, GAMMA, u_next))

        g_r, g_u = jax.grad(total, argnums=(0, 1))(REWARD, U)
        chex.assert_trees_all_equal((g_r, g_u), (jnp.zeros(B), jnp.zeros((B, K))))


if __name__ == "__main__":
    absltest.main()
