"""The SOC objectives (losses.py): hand-computed values, gradient routing, and the SAC reduction."""

import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import tolerances
from absl.testing import absltest

from soc_jax import config as config_lib
from soc_jax import networks
from soc_jax.algos.soc import clustering, losses, targets
from soc_jax.algos.soc.networks import Assigner, make_agent
from soc_jax.config import Config

B = 4


class CriticLossTest(chex.TestCase):
    # B = 4, K = 2; the critic "network" is its own output: critic_apply(p, s, a) = p, [2, B, K].
    Y = jnp.array([[1.675, 1.0], [-0.6625, -0.1], [2.3, 2.12], [2.0, 2.0]])  # [B, K] targets
    OPTION = jnp.array([0, 1, 0, 0])  # [B] w_t
    # Q_i - y. Assigned entries (w_t): member 0 [1, 0, -1, 2], member 1 [0, 2, 0, 0]; every
    # other entry is off by +-1.
    ERR = jnp.array(
        [
            [[1.0, 1.0], [1.0, 0.0], [-1.0, -1.0], [2.0, 1.0]],
            [[0.0, -1.0], [-1.0, 2.0], [0.0, 1.0], [0.0, -1.0]],
        ]
    )  # [2, B, K]

    def _loss_fn(self):
        return self.variant(
            lambda q, y, mask: losses.critic_loss(
                q, lambda p, s, a: p, jnp.zeros((B, 3)), jnp.zeros((B, 1)), y, mask
            )
        )

    @chex.variants(with_jit=True, without_jit=True)
    def test_assigned_heads_hand_computed(self):
        loss_fn = self._loss_fn()
        mask = jax.nn.one_hot(self.OPTION, 2)
        loss, metrics = loss_fn(self.Y + self.ERR, self.Y, mask)
        # sum_i 0.5 * sum_b err^2 / B = 0.5 * ((1 + 0 + 1 + 4) + (0 + 4 + 0 + 0)) / 4 = 1.25
        np.testing.assert_allclose(loss, 1.25, rtol=1e-6)
        chex.assert_shape([loss, metrics["critic/q"], metrics["critic/target"]], ())
        # mean assigned target: (1.675 - 0.1 + 2.3 + 2) / 4 = 1.46875
        np.testing.assert_allclose(metrics["critic/target"], 1.46875, rtol=1e-6)
        # dL/dQ_i[b, w] = mask * (Q - y) / B: only the assigned entries get a gradient.
        g_q = jax.grad(lambda q: loss_fn(q, self.Y, mask)[0])(self.Y + self.ERR)
        np.testing.assert_allclose(g_q, mask[None] * self.ERR / B, atol=1e-6)

    @chex.variants(with_jit=True, without_jit=True)
    def test_all_heads_hand_computed(self):
        # critic_heads=all: the 8 unassigned entries add 8 * 1^2 -> 0.5 * (10 + 8) / 4 = 2.25
        loss, _ = self._loss_fn()(self.Y + self.ERR, self.Y, jnp.ones((B, 2)))
        np.testing.assert_allclose(loss, 2.25, rtol=1e-6)
        self.assertTrue(np.isfinite(loss))

    @chex.variants(with_jit=True, without_jit=True)
    def test_no_gradient_into_target(self):
        loss_fn = self._loss_fn()
        g_y = jax.grad(lambda y: loss_fn(self.Y + self.ERR, y, jnp.ones((B, 2)))[0])(self.Y)
        chex.assert_trees_all_equal(g_y, jnp.zeros_like(self.Y))


def _real_networks(num_options: int, observation_size: int = 3, action_size: int = 2):
    """The real flax policy and critics at hidden size 8, initialised in one jitted call.

    Returns:
        agent, policy params, critic params and a differently initialised target critic.
    """
    cfg = config_lib.replace(Config(), num_options=num_options, hidden_size=8)
    agent = make_agent(cfg, observation_size, action_size)

    @jax.jit
    def init(key):
        k_pi, k_q, k_target = jax.random.split(key, 3)
        obs, act = jnp.zeros((1, observation_size)), jnp.zeros((1, action_size))
        return (
            agent.policy.init(k_pi, obs),
            agent.critic.init(k_q, obs, act),
            agent.critic.init(k_target, obs, act),
        )

    return (agent, *init(jax.random.key(num_options)))


def _stub_policy(params, obs):
    """One free (mu, log_std) pair per option: params {"mu", "log_std"} [K, A] -> [B, K, A]."""
    shape = obs.shape[:1] + params["mu"].shape
    return jnp.broadcast_to(params["mu"], shape), jnp.broadcast_to(params["log_std"], shape)


def _reference_log_prob(pre_tanh, mu, log_std):
    """log pi(tanh(u)) of a tanh-squashed diagonal Gaussian, written anew. [..., A] -> [...]."""
    log_normal = jax.scipy.stats.norm.logpdf(pre_tanh, mu, jnp.exp(log_std))
    return jnp.sum(log_normal - jnp.log1p(-(jnp.tanh(pre_tanh) ** 2)), axis=-1)


class PolicyLossTest(chex.TestCase):
    # B = 4, K = 3, A = 1. The critic ignores the action: Q = params, [2, B, K].
    OPTION = jnp.array([0, 0, 2, 2])  # option 1 has no tuple
    Q = jnp.array(
        [
            [[1.0, 9.0, 9.0], [3.0, 9.0, 9.0], [9.0, 9.0, -2.0], [9.0, 9.0, 4.0]],
            [[5.0, 0.0, 0.0], [7.0, 0.0, 0.0], [0.0, 0.0, 3.0], [0.0, 0.0, 6.0]],
        ]
    )  # min over members at w_t: [1, 3, -2, 4]
    POLICY = {"mu": jnp.array([[0.2], [-0.4], [0.7]]), "log_std": jnp.array([[-0.3], [0.1], [0.0]])}

    def _loss_fn(self):
        return self.variant(
            lambda policy, alpha, key: losses.policy_loss(
                policy,
                _stub_policy,
                lambda p, s, a: p,
                self.Q,
                jnp.zeros((B, 2)),
                self.OPTION,
                alpha,
                key,
            )
        )

    @chex.variants(with_jit=True, without_jit=True)
    def test_hand_computed_without_entropy(self):
        loss, metrics = self._loss_fn()(self.POLICY, jnp.zeros(3), jax.random.key(0))
        # sum_w mean_{w_t = w} -min Q: option 0 -(1 + 3) / 2 = -2, option 2 -(-2 + 4) / 2 = -1,
        # total -3 (a plain batch mean would give -1.5).
        np.testing.assert_allclose(loss, -3.0, rtol=1e-6)
        chex.assert_shape(metrics["policy/log_prob"], (B,))
        chex.assert_shape(metrics["policy/entropy"], ())

    @chex.variants(with_jit=True, without_jit=True)
    def test_entropy_term_against_reference(self):
        alpha, key = jnp.array([0.5, 3.0, 2.0]), jax.random.key(1)
        loss, metrics = self._loss_fn()(self.POLICY, alpha, key)
        mu = self.POLICY["mu"][self.OPTION]  # [B, A]
        log_std = self.POLICY["log_std"][self.OPTION]
        pre_tanh = mu + jnp.exp(log_std) * jax.random.normal(key, mu.shape)
        log_prob = _reference_log_prob(pre_tanh, mu, log_std)  # [B]
        # The package's log-prob against this one: A = 1 term each, of a few ops on log_std,
        # the squashing and log(2 pi); the losses add B of them, scaled by alpha <= 3.
        np.testing.assert_allclose(
            metrics["policy/log_prob"], log_prob, **tolerances.float32(8, log_prob)
        )
        q_w = jnp.array([1.0, 3.0, -2.0, 4.0])
        per_tuple = alpha[self.OPTION] * log_prob - q_w
        expected = jnp.mean(per_tuple[:2]) + jnp.mean(per_tuple[2:])  # options 0 and 2
        np.testing.assert_allclose(loss, expected, **tolerances.float32(8 + B, per_tuple))
        np.testing.assert_allclose(
            metrics["policy/entropy"], -jnp.mean(log_prob), **tolerances.float32(8 + B, log_prob)
        )

    @chex.variants(with_jit=True, without_jit=True)
    def test_option_without_tuples_gets_zero_gradient(self):
        loss_fn = self._loss_fn()
        g = jax.grad(lambda p: loss_fn(p, jnp.array([0.5, 3.0, 2.0]), jax.random.key(2))[0])(
            self.POLICY
        )
        for name in ("mu", "log_std"):
            np.testing.assert_array_equal(g[name][1], jnp.zeros(1))  # option 1: exactly zero
            self.assertTrue(np.all(g[name][jnp.array([0, 2])] != 0.0))  # options 0 and 2 do learn

    @chex.variants(with_jit=True, without_jit=True)
    def test_no_gradient_into_alpha(self):
        loss_fn = self._loss_fn()
        g_alpha = jax.grad(lambda a: loss_fn(self.POLICY, a, jax.random.key(3))[0])(jnp.ones(3))
        chex.assert_trees_all_equal(g_alpha, jnp.zeros(3))

    def test_real_network_option_slice_gets_zero_gradient(self):
        # K = 3, A = 2: the output layer has 2 * K * A = 12 columns, option w owns [4w, 4w + 4).
        agent, policy_params, critic_params, _ = _real_networks(num_options=3)
        obs = jax.random.normal(jax.random.key(5), (B, 3))

        def loss(policy_params):
            return losses.policy_loss(
                policy_params,
                agent.policy.apply,
                agent.critic.apply,
                critic_params,
                obs,
                self.OPTION,
                jnp.ones(3),
                jax.random.key(6),
            )[0]

        g = jax.jit(jax.grad(loss))(policy_params)["params"]["MLP_0"]["Dense_2"]
        chex.assert_shape(g["kernel"], (8, 12))
        np.testing.assert_array_equal(g["kernel"][:, 4:8], jnp.zeros((8, 4)))
        np.testing.assert_array_equal(g["bias"][4:8], jnp.zeros(4))
        for w in (0, 2):
            self.assertGreater(float(jnp.abs(g["bias"][4 * w : 4 * w + 4]).min()), 0.0)


class AlphaLossTest(chex.TestCase):
    @chex.variants(with_jit=True, without_jit=True)
    def test_hand_computed_value_and_gradients(self):
        # K = 3, options [0, 0, 0, 1] (option 2 has no tuple), target entropy -1.
        loss_fn = self.variant(
            lambda la, lp: losses.alpha_loss(la, lp, jnp.array([0, 0, 0, 1]), -1.0)
        )
        log_alpha, log_prob = jnp.array([0.5, -1.0, 2.0]), jnp.array([1.0, 2.0, 3.0, -1.0])
        loss, metrics = loss_fn(log_alpha, log_prob)
        # option 0: -0.5 * mean(0, 1, 2) = -0.5; option 1: -(-1) * (-1 - 1) = -2; total -2.5
        np.testing.assert_allclose(loss, -2.5, rtol=1e-6)
        np.testing.assert_allclose(metrics["alpha/mean"], np.mean(np.exp(log_alpha)), rtol=1e-6)
        # dL/dlog_alpha_w = -mean_{w_t = w}(log pi + H): [-1, 2, 0]; option 2 exactly 0.
        g_la, g_lp = jax.grad(lambda la, lp: loss_fn(la, lp)[0], argnums=(0, 1))(
            log_alpha, log_prob
        )
        np.testing.assert_allclose(g_la, jnp.array([-1.0, 2.0, 0.0]), rtol=1e-6)
        chex.assert_trees_all_equal(g_la[2], jnp.zeros(()))
        chex.assert_trees_all_equal(g_lp, jnp.zeros(B))  # log-probs held constant


class TerminationLossTest(chex.TestCase):
    # B = 4, K = 2, xi = 0.01, and beta itself is the parameter: termination_apply(p, s') = p.
    OPTION = jnp.array([0, 1, 1, 0])
    TERMINAL = jnp.array([0.0, 0.0, 0.0, 1.0])
    Q_NEXT = jnp.array([[3.0, 0.0], [0.0, -1.0], [5.0, 0.5], [2.0, 7.0]])  # [B, K]
    V_NEXT = jnp.array([1.0, 1.0, 0.0, 0.0])  # [B]
    # Q_Omega(s', w_t) - V + xi: [3 - 1, -1 - 1, 0.5 - 0, 2 - 0] + 0.01 = [2.01, -1.99, 0.51, 2.01]

    def _loss_fn(self, xi=0.01, relative=False):
        return self.variant(
            lambda beta, q, v: losses.termination_loss(
                beta,
                lambda p, s: p,
                jnp.zeros((B, 3)),
                self.OPTION,
                self.TERMINAL,
                q,
                v,
                xi,
                relative,
            )
        )

    @chex.variants(with_jit=True, without_jit=True)
    def test_hand_computed_value_and_gradient_signs(self):
        loss_fn = self._loss_fn()
        beta = jnp.full((B, 2), 0.5)
        loss, metrics = loss_fn(beta, self.Q_NEXT, self.V_NEXT)
        # mean((1 - d) beta adv) = 0.5 * (2.01 - 1.99 + 0.51 + 0) / 4 = 0.06625
        np.testing.assert_allclose(loss, 0.06625, rtol=1e-5)
        np.testing.assert_allclose(metrics["termination/beta"], 0.5, rtol=1e-6)
        g = jax.grad(lambda b: loss_fn(b, self.Q_NEXT, self.V_NEXT)[0])(beta)
        # dL/dbeta[b, w_t] = (1 - d) adv / B = [0.5025, -0.4975, 0.1275, 0]; 0 off w_t.
        expected = jnp.array([[0.5025, 0.0], [0.0, -0.4975], [0.0, 0.1275], [0.0, 0.0]])
        np.testing.assert_allclose(g, expected, rtol=1e-5)
        # Descent lowers beta where the option beats V - xi (rows 0, 2) and raises it where it
        # does not (row 1); the terminal row 3 gets nothing.
        new_beta = beta - 0.1 * g
        self.assertLess(float(new_beta[0, 0]), 0.5)
        self.assertGreater(float(new_beta[1, 1]), 0.5)
        self.assertLess(float(new_beta[2, 1]), 0.5)
        chex.assert_trees_all_equal(g[3], jnp.zeros(2))

    @chex.variants(with_jit=True, without_jit=True)
    def test_regulariser_moves_the_boundary_to_v_minus_xi(self):
        # Q - V = -xi / 2 = -0.005 in every row: advantage +0.005 > 0, so beta is still pushed down.
        loss_fn = self._loss_fn(xi=0.01)
        q_next = jnp.full((B, 2), -0.005)
        g = jax.grad(lambda b: loss_fn(b, q_next, jnp.zeros(B))[0])(jnp.full((B, 2), 0.5))
        g_w = jnp.take_along_axis(g, self.OPTION[:, None], axis=1)[:, 0]
        np.testing.assert_allclose(g_w, jnp.array([0.005, 0.005, 0.005, 0.0]) / B, rtol=1e-4)

    @chex.variants(with_jit=True, without_jit=True)
    def test_no_gradient_into_option_values(self):
        loss_fn = self._loss_fn()
        g_q, g_v = jax.grad(lambda q, v: loss_fn(jnp.full((B, 2), 0.5), q, v)[0], argnums=(0, 1))(
            self.Q_NEXT, self.V_NEXT
        )
        chex.assert_trees_all_equal((g_q, g_v), (jnp.zeros((B, 2)), jnp.zeros(B)))

    @chex.variants(with_jit=True, without_jit=True)
    def test_relative_regulariser_is_xi_times_mean_abs_value(self):
        # mean |V| = mean(|-1|, 1, 0, 0) = 0.5, so relative xi = 0.02 is absolute xi = 0.01.
        v_next = jnp.array([-1.0, 1.0, 0.0, 0.0])
        beta = jnp.full((B, 2), 0.5)
        rel, abs_ = self._loss_fn(0.02, relative=True), self._loss_fn(0.01)
        (l_rel, m_rel), (l_abs, m_abs) = (
            rel(beta, self.Q_NEXT, v_next),
            abs_(beta, self.Q_NEXT, v_next),
        )
        np.testing.assert_allclose(l_rel, l_abs, rtol=1e-6)
        np.testing.assert_allclose(m_rel["termination/xi"], 0.01, rtol=1e-6)
        np.testing.assert_allclose(m_abs["termination/xi"], 0.01, rtol=1e-6)

    @chex.variants(with_jit=True, without_jit=True)
    def test_relative_regulariser_is_invariant_to_the_return_scale(self):
        # Rewards x c scale Q and V by c: the relative loss's gradient scales by c, so its
        # direction (what Adam follows) is unchanged; the absolute one's is not.
        beta, c = jnp.full((B, 2), 0.5), 1024.0  # a power of 2: scaling is exact
        v_next = jnp.array([1.0, 1.0, 0.0, 0.1])
        q_next = self.Q_NEXT.at[1, 1].set(0.995)  # advantage -0.005 before xi

        def grads(relative, scale):
            loss_fn = self._loss_fn(0.01, relative)
            return jax.grad(lambda b: loss_fn(b, scale * q_next, scale * v_next)[0])(beta)

        np.testing.assert_allclose(grads(True, c), c * grads(True, 1.0), rtol=1e-5)
        # Absolute xi = 0.01 outweighs -0.005 at scale 1 (beta pushed down) but not at scale c.
        self.assertGreater(float(grads(False, 1.0)[1, 1]), 0.0)
        self.assertLess(float(grads(False, c)[1, 1]), 0.0)


def _largest(tree) -> float:
    return max(float(jnp.max(jnp.abs(leaf))) for leaf in jax.tree.leaves(tree))


# The SOC and SAC programs below differ in their sums: an entry adds at most the layers' fan-ins
# (obs 3 + action 2, then two layers of 8) and a batch mean over B rows.
TERMS = 3 + 2 + 8 + 8 + B


class SacReductionTest(chex.TestCase):
    """K = 1 and beta = 0: the SOC target and losses are SAC's, on the same params and keys."""

    O, A, GAMMA, ENTROPY = 3, 2, 0.9, -2.0

    @classmethod
    def setUpClass(cls):
        super().setUpClass()
        # The target critic differs from the online one, as it does after any update.
        cls.agent, cls.policy_params, cls.critic_params, cls.target_critic = _real_networks(1)
        cls.log_alpha = jnp.array([math.log(0.3)])
        k_obs, k_next, k_act, k_r = jax.random.split(jax.random.key(2), 4)
        cls.obs = jax.random.normal(k_obs, (B, cls.O))  # [B, O] s_tm1
        cls.next_obs = jax.random.normal(k_next, (B, cls.O))  # [B, O] s_t
        cls.action = jax.random.uniform(k_act, (B, cls.A), minval=-1.0, maxval=1.0)
        cls.reward = jax.random.normal(k_r, (B,))
        cls.terminal = jnp.array([0.0, 1.0, 0.0, 0.0])

    # --- SAC, written out plainly (Haarnoja et al. 2018, v2), with its own log-prob. ---

    def _sac_sample(self, policy_params, obs, noise):
        mu, log_std = self.agent.policy.apply(policy_params, obs)  # [B, 1, A]
        mu, log_std = mu[:, 0], log_std[:, 0]
        pre_tanh = mu + jnp.exp(log_std) * noise
        return jnp.tanh(pre_tanh), _reference_log_prob(pre_tanh, mu, log_std)

    def _sac_target(self, key):
        noise = jax.random.normal(key, (B, 1, self.A))[:, 0]  # the draw option_values makes
        a_tp1, log_pi_tp1 = self._sac_sample(self.policy_params, self.next_obs, noise)
        q_tp1 = jnp.min(self.agent.critic.apply(self.target_critic, self.next_obs, a_tp1), 0)[:, 0]
        v_tp1 = q_tp1 - jnp.exp(self.log_alpha[0]) * log_pi_tp1
        return self.reward + self.GAMMA * (1.0 - self.terminal) * v_tp1  # [B]

    def _sac_critic_loss(self, critic_params, y):
        q_tm1 = self.agent.critic.apply(critic_params, self.obs, self.action)[..., 0]  # [2, B]
        return jnp.sum(0.5 * jnp.mean((q_tm1 - y) ** 2, axis=1))

    def _sac_policy_loss(self, policy_params, key):
        a, log_pi = self._sac_sample(policy_params, self.obs, jax.random.normal(key, (B, self.A)))
        q = jnp.min(self.agent.critic.apply(self.critic_params, self.obs, a), 0)[:, 0]
        return jnp.mean(jnp.exp(self.log_alpha[0]) * log_pi - q), log_pi

    def _sac_alpha_loss(self, log_alpha, log_pi):
        return jnp.mean(-log_alpha * (log_pi + self.ENTROPY))

    # --- SOC, through the package. ---

    def _soc_target(self, key):
        q_next, pi_next, v_next = targets.option_values(
            self.agent.policy.apply,
            self.agent.critic.apply,
            self.policy_params,
            self.target_critic,
            self.log_alpha,
            self.next_obs,
            key,
            1.0,
        )
        np.testing.assert_allclose(pi_next, jnp.ones((B, 1)))
        u_next = targets.arrival_value(jnp.zeros((B, 1)), q_next, v_next)  # beta = 0
        return targets.soft_option_target(self.reward, self.terminal, self.GAMMA, u_next)

    def test_critic_target_and_loss(self):
        key = jax.random.key(3)
        y_sac, y_soc = self._sac_target(key), self._soc_target(key)
        chex.assert_shape(y_soc, (B, 1))
        np.testing.assert_allclose(y_soc[:, 0], y_sac, **tolerances.float32(TERMS, y_sac))
        np.testing.assert_allclose(y_sac[1], self.reward[1])  # the terminal row
        soc = lambda p: losses.critic_loss(
            p, self.agent.critic.apply, self.obs, self.action, y_soc, jnp.ones((B, 1))
        )[0]
        sac = lambda p: self._sac_critic_loss(p, y_sac)
        np.testing.assert_allclose(
            soc(self.critic_params), sac(self.critic_params), **tolerances.float32(TERMS, y_sac)
        )
        g_sac = jax.grad(sac)(self.critic_params)
        chex.assert_trees_all_close(
            jax.grad(soc)(self.critic_params), g_sac, **tolerances.float32(TERMS, _largest(g_sac))
        )

    def test_policy_and_temperature_losses(self):
        key = jax.random.key(4)
        option = jnp.zeros(B, jnp.int32)

        def soc(policy_params):
            return losses.policy_loss(
                policy_params,
                self.agent.policy.apply,
                self.agent.critic.apply,
                self.critic_params,
                self.obs,
                option,
                jnp.exp(self.log_alpha),
                key,
            )

        (l_soc, m_soc), g_soc = jax.value_and_grad(soc, has_aux=True)(self.policy_params)
        (l_sac, log_pi), g_sac = jax.value_and_grad(
            lambda p: self._sac_policy_loss(p, key), has_aux=True
        )(self.policy_params)
        np.testing.assert_allclose(l_soc, l_sac, **tolerances.float32(TERMS, log_pi))
        np.testing.assert_allclose(
            m_soc["policy/log_prob"], log_pi, **tolerances.float32(TERMS, log_pi)
        )
        chex.assert_trees_all_close(g_soc, g_sac, **tolerances.float32(TERMS, _largest(g_sac)))

        soc_alpha = lambda la: losses.alpha_loss(
            la, m_soc["policy/log_prob"], option, self.ENTROPY
        )[0]
        sac_alpha = lambda la: self._sac_alpha_loss(la[0], log_pi)
        alpha_terms = log_pi + self.ENTROPY
        np.testing.assert_allclose(
            soc_alpha(self.log_alpha),
            sac_alpha(self.log_alpha),
            **tolerances.float32(TERMS, alpha_terms),
        )
        np.testing.assert_allclose(
            jax.grad(soc_alpha)(self.log_alpha),
            jax.grad(sac_alpha)(self.log_alpha),
            **tolerances.float32(TERMS, alpha_terms),
        )


class AssignerLossTest(chex.TestCase):
    """The DEC assigner loss on a real tiny Assigner (input 3, latent 2, hidden 8, K = 2)."""

    WEIGHTS = losses.AssignerWeights(
        kl=2.0, rec=3.0, vat=5.0, act=7.0, sparsity=11.0, variance=13.0
    )
    PAIR = jnp.array([1, 2, 3, 0])

    def setUp(self):
        super().setUp()
        self.assigner = Assigner(input_size=3, latent_dim=2, hidden_size=8, num_options=2)
        self.x = jax.random.normal(jax.random.key(0), (B, 3))
        self.params = self.assigner.init(jax.random.key(1), self.x)
        self.z, self.x_hat, centres = self.assigner.apply(self.params, self.x)
        self.q = clustering.soft_assignment(self.z, centres, 1.0)  # [B, K]
        self.p = clustering.target_distribution(self.q)

    def _loss(self, p, noise, d_act, params=None):
        return losses.assigner_loss(
            self.params if params is None else params,
            self.assigner,
            self.x,
            p,
            noise,
            self.PAIR,
            d_act,
            self.WEIGHTS,
            1.0,
        )

    @chex.variants(with_jit=True, without_jit=True)
    def test_terms_against_reference(self):
        noise = 0.5 * jax.random.normal(jax.random.key(2), (B, 3))
        d_act = jnp.array([0.1, 0.2, 0.3, 0.4])
        loss, m = self.variant(self._loss)(self.p, noise, d_act)
        kl = jnp.mean(jnp.sum(self.p * jnp.log(self.p / self.q), axis=1))
        rec = jnp.mean(jnp.sum((self.x - self.x_hat) ** 2, axis=1))
        z_noisy, centres = self.assigner.apply(self.params, self.x + noise, method=Assigner.encode)
        q_noisy = clustering.soft_assignment(z_noisy, centres, 1.0)
        vat = jnp.mean(jnp.sum(self.q * jnp.log(self.q / q_noisy), axis=1))
        act = jnp.mean((jnp.linalg.norm(self.z - self.z[self.PAIR], axis=1) - d_act) ** 2)
        sparsity = jnp.sum((jnp.mean(self.q, 0) - 0.5) ** 2)
        variance = -jnp.sum(jnp.var(self.q, 0))
        for name, value in [
            ("kl", kl),
            ("reconstruction", rec),
            ("vat", vat),
            ("actionable", act),
            ("sparsity", sparsity),
            ("variance", variance),
        ]:
            np.testing.assert_allclose(m[f"assigner/{name}"], value, rtol=1e-4, atol=1e-7)
        self.assertGreater(float(m["assigner/vat"]), 0.0)  # a real perturbation moves q
        expected = 2 * kl + 3 * rec + 5 * vat + 7 * act + 11 * sparsity + 13 * variance
        np.testing.assert_allclose(loss, expected, rtol=1e-4)

    @chex.variants(with_jit=True, without_jit=True)
    def test_vat_is_zero_without_noise(self):
        _, m = self.variant(self._loss)(self.p, jnp.zeros((B, 3)), jnp.zeros(B))
        np.testing.assert_allclose(m["assigner/vat"], 0.0, atol=1e-7)
        vat = self.variant(
            lambda params: losses.vat_loss(
                params, self.assigner, self.x, self.q, jnp.zeros((B, 3)), 1.0
            )
        )(self.params)
        np.testing.assert_allclose(vat, 0.0, atol=1e-7)

    @chex.variants(with_jit=True, without_jit=True)
    def test_actionable_term_is_zero_when_distances_match(self):
        d_act = jnp.linalg.norm(self.z - self.z[self.PAIR], axis=1)  # |z_i - z_j| exactly
        _, m = self.variant(self._loss)(self.p, jnp.zeros((B, 3)), d_act)
        np.testing.assert_allclose(m["assigner/actionable"], 0.0, atol=1e-9)
        _, m_off = self.variant(self._loss)(self.p, jnp.zeros((B, 3)), d_act + 1.0)
        np.testing.assert_allclose(m_off["assigner/actionable"], 1.0, rtol=1e-4)  # (-1)^2

    @chex.variants(with_jit=True, without_jit=True)
    def test_kl_is_zero_when_target_equals_q(self):
        _, m = self.variant(self._loss)(self.q, jnp.zeros((B, 3)), jnp.zeros(B))
        np.testing.assert_allclose(m["assigner/kl"], 0.0, atol=1e-6)

    @chex.variants(with_jit=True, without_jit=True)
    def test_no_gradient_into_held_constant_inputs(self):
        loss_fn = self.variant(lambda p, d: self._loss(p, jnp.zeros((B, 3)), d)[0])
        g_p, g_d = jax.grad(loss_fn, argnums=(0, 1))(self.p, jnp.ones(B))
        chex.assert_trees_all_equal((g_p, g_d), (jnp.zeros((B, 2)), jnp.zeros(B)))
        noise = jax.random.normal(jax.random.key(3), (B, 3))
        g_q = jax.grad(
            lambda q: losses.vat_loss(self.params, self.assigner, self.x, q, noise, 1.0)
        )(self.q)
        chex.assert_trees_all_equal(g_q, jnp.zeros((B, 2)))
        g_params = jax.grad(lambda params: self._loss(self.p, noise, jnp.ones(B), params)[0])(
            self.params
        )
        self.assertTrue(all(np.all(np.isfinite(g)) for g in jax.tree.leaves(g_params)))
        self.assertGreater(float(jnp.abs(g_params["params"]["centres"]).sum()), 0.0)

    def test_kl_rows_hand_computed(self):
        p = jnp.array([[1.0, 0.0], [0.5, 0.5]])
        q = jnp.array([[0.5, 0.5], [0.25, 0.75]])
        # row 0: 1 * log(1 / 0.5) + 0 log 0 = log 2
        # row 1: 0.5 log(0.5 / 0.25) + 0.5 log(0.5 / 0.75) = 0.5 log 2 + 0.5 log(2/3)
        expected = jnp.array([math.log(2.0), 0.5 * math.log(2.0) + 0.5 * math.log(2.0 / 3.0)])
        np.testing.assert_allclose(losses.kl_rows(p, q), expected, rtol=1e-6)

    def test_gaussian_sym_kl_hand_computed(self):
        # N(0, 1) vs N(1, 1): each KL is 0.5 * 1^2 = 0.5, the sum 1. A second dim, N(0, 1) vs
        # N(0, e^2) (log std 1): 0.5 (e^2 + 0) / 1 + 0.5 (1 + 0) / e^2 - 1.
        mu1, mu2 = jnp.array([0.0, 0.0]), jnp.array([1.0, 0.0])
        ls1, ls2 = jnp.array([0.0, 0.0]), jnp.array([0.0, 1.0])
        e2 = math.exp(2.0)
        expected = 1.0 + 0.5 * e2 + 0.5 / e2 - 1.0
        np.testing.assert_allclose(
            networks.gaussian_sym_kl(mu1, ls1, mu2, ls2), expected, rtol=1e-6
        )
        np.testing.assert_allclose(networks.gaussian_sym_kl(mu2, ls2, mu2, ls2), 0.0, atol=1e-7)


if __name__ == "__main__":
    absltest.main()
