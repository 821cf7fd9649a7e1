"""DEC's soft assignment and target distribution, and k-means in JAX (clustering.py)."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import tolerances
from absl.testing import absltest

from soc_jax.algos.soc import clustering


def _row_entropy(p: jax.Array) -> jax.Array:
    return -jnp.sum(p * jnp.log(p), axis=-1)


class SoftAssignmentTest(chex.TestCase):
    # Two 1-d points, two centres: z = [0, 1], u = [0, 2].
    Z = jnp.array([[0.0], [1.0]])
    CENTRES = jnp.array([[0.0], [2.0]])

    @chex.variants(with_jit=True, without_jit=True)
    def test_hand_computed_two_points_two_centres(self):
        q = self.variant(clustering.soft_assignment)(self.Z, self.CENTRES)
        # nu = 1: kernel (1 + d^2)^-1. Point 0: d^2 = [0, 4] -> [1, 1/5] -> q = [5/6, 1/6].
        # Point 1: d^2 = [1, 1] -> q = [1/2, 1/2].
        np.testing.assert_allclose(q, jnp.array([[5 / 6, 1 / 6], [0.5, 0.5]]), rtol=1e-6)
        p = self.variant(clustering.target_distribution)(q)
        # f = column sums = [5/6 + 1/2, 1/6 + 1/2] = [4/3, 2/3].
        # Point 0: q^2 / f = [(25/36) / (4/3), (1/36) / (2/3)] = [25/48, 2/48] -> [25/27, 2/27].
        # Point 1: [(1/4) / (4/3), (1/4) / (2/3)] = [3/16, 6/16] -> [1/3, 2/3].
        np.testing.assert_allclose(p, jnp.array([[25 / 27, 2 / 27], [1 / 3, 2 / 3]]), rtol=1e-6)

    @chex.variants(with_jit=True, without_jit=True)
    def test_hand_computed_other_degrees_of_freedom(self):
        q = self.variant(lambda z, u: clustering.soft_assignment(z, u, 3.0))(self.Z, self.CENTRES)
        # nu = 3: kernel (1 + d^2 / 3)^-2. Point 0: [1, (7/3)^-2] = [1, 9/49] -> [49/58, 9/58].
        np.testing.assert_allclose(q[0], jnp.array([49 / 58, 9 / 58]), rtol=1e-6)
        np.testing.assert_allclose(q[1], jnp.array([0.5, 0.5]), rtol=1e-6)

    @chex.variants(with_jit=True, without_jit=True)
    def test_rows_sum_to_one(self):
        k_z, k_u = jax.random.split(jax.random.key(0))
        z, centres = jax.random.normal(k_z, (16, 2)), jax.random.normal(k_u, (3, 2))
        q = self.variant(clustering.soft_assignment)(z, centres)
        p = self.variant(clustering.target_distribution)(q)
        chex.assert_shape([q, p], (16, 3))
        np.testing.assert_allclose(jnp.sum(q, axis=1), jnp.ones(16), rtol=1e-6)
        np.testing.assert_allclose(jnp.sum(p, axis=1), jnp.ones(16), rtol=1e-6)
        self.assertTrue(np.all(q > 0) and np.all(p > 0))

    def test_target_is_sharper_than_q(self):
        # Rows paired with their mirror image make every cluster frequency f_w equal, so
        # p ~ q^2 row by row: strictly sharper for every non-uniform row.
        q_half = jax.nn.softmax(jax.random.normal(jax.random.key(1), (8, 2)), axis=-1)
        q = jnp.concatenate([q_half, q_half[:, ::-1]])  # [16, 2]
        p = clustering.target_distribution(q)
        self.assertTrue(np.all(_row_entropy(p) < _row_entropy(q)))
        # On unbalanced soft assignments of random points, sharper on average.
        k_z, k_u = jax.random.split(jax.random.key(2))
        q = clustering.soft_assignment(
            jax.random.normal(k_z, (64, 2)), jax.random.normal(k_u, (3, 2))
        )
        p = clustering.target_distribution(q)
        self.assertLess(float(jnp.mean(_row_entropy(p))), float(jnp.mean(_row_entropy(q))))

    def test_squared_distances(self):
        d2 = clustering.squared_distances(
            jnp.array([[0.0, 0.0], [1.0, 2.0]]), jnp.array([[1.0, 0.0], [0.0, 0.0], [3.0, 4.0]])
        )
        # [[1, 0, 25], [0 + 4, 1 + 4, 4 + 4]]
        np.testing.assert_allclose(d2, jnp.array([[1.0, 0.0, 25.0], [4.0, 5.0, 8.0]]))


class BalancedTargetTest(chex.TestCase):
    @chex.variants(with_jit=True, without_jit=True)
    def test_hand_computed_two_points_two_centres(self):
        q = jnp.array([[5 / 6, 1 / 6], [0.5, 0.5]])
        p = self.variant(lambda q: clustering.balanced_target(q, 60))(q)
        # Sinkhorn scales rows and columns of q^2, so the cross ratio p00 p11 / (p01 p10) stays
        # (25/36 * 1/4) / (1/36 * 1/4) = 25. Rows and columns summing to 1 make p = [[a, 1 - a],
        # [1 - a, a]] with a^2 / (1 - a)^2 = 25: a = 5/6. The point between the centres goes to
        # the cluster that the first point leaves empty; DEC's target gives it [1/3, 2/3].
        np.testing.assert_allclose(p, jnp.array([[5 / 6, 1 / 6], [1 / 6, 5 / 6]]), rtol=1e-5)

    def test_every_cluster_gets_equal_mass_and_rows_stay_distributions(self):
        z = 0.5 * jax.random.normal(jax.random.key(5), (48, 2)) + jnp.array([3.0, 0.0])
        centres = jnp.array([[3.0, 0.0], [-3.0, 0.0], [0.0, 3.0], [0.0, -3.0]])
        q = clustering.soft_assignment(z, centres)  # every point near centre 0
        assert float(jnp.min(jnp.sum(q, axis=0))) < 0.5 * 48 / 4  # q itself is unbalanced
        p = clustering.balanced_target(q, 50)
        np.testing.assert_allclose(jnp.sum(p, axis=1), jnp.ones(48), rtol=1e-5)
        np.testing.assert_allclose(jnp.sum(p, axis=0), jnp.full(4, 12.0), rtol=1e-3)
        # DEC's one division by f leaves the small clusters small.
        dec = clustering.target_distribution(q)
        self.assertGreater(float(jnp.std(jnp.sum(dec, axis=0))), 1.0)

    def test_balanced_input_gives_the_dec_target(self):
        # Mirrored rows make every column mass of q^2 (and of q) equal: nothing to balance, so
        # the balanced target is the row-normalised q^2, which is DEC's target here.
        q_half = jax.nn.softmax(jax.random.normal(jax.random.key(6), (8, 2)), axis=-1)
        q = jnp.concatenate([q_half, q_half[:, ::-1]])
        # Ten balancing passes, each normalising over the 16 rows and the 2 columns, against
        # one: probabilities of size <= 1.
        np.testing.assert_allclose(
            clustering.balanced_target(q, 10),
            clustering.target_distribution(q),
            **tolerances.float32(10 * (16 + 2), 1.0),
        )

    def test_zero_probabilities_stay_finite(self):
        q = jnp.array([[1.0, 0.0], [1.0, 0.0], [0.5, 0.5], [1.0, 0.0]])
        p = clustering.balanced_target(q, 20)
        self.assertTrue(bool(jnp.all(jnp.isfinite(p))))
        np.testing.assert_allclose(jnp.sum(p, axis=1), jnp.ones(4), rtol=1e-5)


class KMeansTest(chex.TestCase):
    TRUE_CENTRES = jnp.array([[0.0, 0.0], [6.0, 0.0], [0.0, 6.0]])

    def _blobs(self) -> jax.Array:
        noise = 0.2 * jax.random.normal(jax.random.key(3), (3, 30, 2))
        return (self.TRUE_CENTRES[:, None, :] + noise).reshape(90, 2)

    @chex.variants(with_jit=True, without_jit=True)
    def test_recovers_separated_blobs(self):
        x = self._blobs()
        centres = self.variant(lambda k, x: clustering.kmeans(k, x, 3, 10))(jax.random.key(4), x)
        chex.assert_shape(centres, (3, 2))
        # Up to a permutation: each true centre has exactly one recovered centre near it.
        d = np.sqrt(np.asarray(clustering.squared_distances(self.TRUE_CENTRES, centres)))
        match = d.argmin(axis=1)
        self.assertEqual(sorted(match.tolist()), [0, 1, 2])
        np.testing.assert_array_less(d.min(axis=1), 0.15)  # blob means are within ~0.04
        self.assertLess(float(clustering.inertia(x, centres)), 0.1)  # ~2 * 0.2^2 = 0.08

    def test_plus_plus_seeds_are_data_points_in_distinct_blobs(self):
        x = self._blobs()
        seeds = clustering.kmeans_plus_plus(jax.random.key(5), x, 3)
        d_to_data = clustering.squared_distances(seeds, x)  # [3, 90]
        np.testing.assert_allclose(jnp.min(d_to_data, axis=1), jnp.zeros(3), atol=1e-12)
        blob = np.asarray(jnp.argmin(d_to_data, axis=1)) // 30
        self.assertEqual(sorted(blob.tolist()), [0, 1, 2])

    def test_lloyd_hand_computed_and_empty_cluster_keeps_its_centre(self):
        x = jnp.array([[0.0], [1.0], [10.0], [11.0]])
        # One iteration from [0, 10, 100]: members {0, 1}, {10, 11}, {} -> [0.5, 10.5, 100].
        centres = clustering.lloyd(x, jnp.array([[0.0], [10.0], [100.0]]), 1)
        np.testing.assert_allclose(centres, jnp.array([[0.5], [10.5], [100.0]]))

    def test_kmeans_runs_under_the_key_reuse_checker(self):
        # Tests run under jax.debug_key_reuse(True). Fails while kmeans_plus_plus
        # indexes a closed-over key array inside its fori_loop (keys[i]), which the checker
        # reports as a key consumed on every iteration of the loop.
        x = self._blobs()
        with jax.debug_key_reuse(True):
            centres = clustering.kmeans(jax.random.key(6), x, 3, 2)
        self.assertTrue(np.all(np.isfinite(centres)))


if __name__ == "__main__":
    absltest.main()
