"""The functional ring buffer: wrap-around, sampling of filled slots, the newest window."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
from absl.testing import absltest

from soc_jax import buffer as buffer_lib
from soc_jax.types import Transition

O, A = 2, 1


def _example() -> Transition:
    return Transition(
        obs=jnp.zeros(O),
        option=jnp.zeros((), jnp.int32),
        action=jnp.zeros(A),
        reward=jnp.zeros(()),
        terminal=jnp.zeros(()),
        truncated=jnp.zeros(()),
        next_obs=jnp.zeros(O),
    )


def _numbered(first: int, n: int) -> Transition:
    """n transitions numbered first..first+n-1 in every field, so any slot says what it holds."""
    ids = np.arange(first, first + n, dtype=np.float32)  # [n]; numpy: no eager compiles
    return Transition(
        obs=np.stack([ids, -ids], axis=1),
        option=ids.astype(np.int32) % 3,
        action=ids[:, None],
        reward=ids,
        terminal=ids,
        truncated=ids,
        next_obs=np.stack([ids + 0.5, ids], axis=1),
    )


def _assert_consistent(data: Transition) -> None:
    """Every leaf of each row comes from the same stored transition."""
    data = jax.device_get(data)
    ids = data.reward
    np.testing.assert_array_equal(data.obs[:, 0], ids)
    np.testing.assert_array_equal(data.action[:, 0], ids)
    np.testing.assert_array_equal(data.option, ids.astype(np.int32) % 3)
    np.testing.assert_array_equal(data.next_obs[:, 0], ids + 0.5)


class BufferTest(chex.TestCase):
    @chex.variants(with_jit=True, without_jit=True)
    def test_wraps_past_capacity(self):
        add = self.variant(buffer_lib.add)
        buffer = buffer_lib.init_buffer(_example(), 5)
        buffer = add(buffer, _numbered(0, 3))  # slots 0-2 <- 0, 1, 2
        np.testing.assert_array_equal(buffer.data.reward, jnp.array([0.0, 1, 2, 0, 0]))
        self.assertEqual((int(buffer.position), int(buffer.size)), (3, 3))
        buffer = add(buffer, _numbered(3, 3))  # slots 3, 4, 0 <- 3, 4, 5: 0 is overwritten
        np.testing.assert_array_equal(buffer.data.reward, jnp.array([5.0, 1, 2, 3, 4]))
        self.assertEqual((int(buffer.position), int(buffer.size)), (1, 5))
        buffer = add(buffer, _numbered(6, 4))  # slots 1, 2, 3, 4 <- 6, 7, 8, 9
        np.testing.assert_array_equal(buffer.data.reward, jnp.array([5.0, 6, 7, 8, 9]))
        self.assertEqual((int(buffer.position), int(buffer.size)), (0, 5))
        _assert_consistent(buffer.data)
        chex.assert_trees_all_equal_shapes_and_dtypes(
            buffer.data, buffer_lib.init_buffer(_example(), 5).data
        )

    @chex.variants(with_jit=True, without_jit=True)
    def test_sample_returns_filled_slots_only(self):
        buffer = buffer_lib.add(buffer_lib.init_buffer(_example(), 10), _numbered(1, 3))
        # 7 of 10 slots are empty (all zeros, id 0): they must never be drawn.
        batch = self.variant(lambda b, k: buffer_lib.sample(b, k, 500))(buffer, jax.random.key(0))
        chex.assert_shape(batch.obs, (500, O))
        self.assertEqual(set(np.asarray(batch.reward).tolist()), {1.0, 2.0, 3.0})
        _assert_consistent(batch)

    def test_sample_after_wrap_covers_the_whole_buffer(self):
        buffer = buffer_lib.init_buffer(_example(), 4)
        buffer = buffer_lib.add(buffer_lib.add(buffer, _numbered(1, 3)), _numbered(4, 3))
        batch = buffer_lib.sample(buffer, jax.random.key(1), 400)
        self.assertEqual(set(np.asarray(batch.reward).tolist()), {3.0, 4.0, 5.0, 6.0})

    @chex.variants(with_jit=True, without_jit=True)
    def test_newest_in_arrival_order(self):
        newest = self.variant(buffer_lib.newest, static_argnums=1)
        buffer = buffer_lib.add(buffer_lib.init_buffer(_example(), 5), _numbered(0, 3))
        np.testing.assert_array_equal(newest(buffer, 2).reward, jnp.array([1.0, 2.0]))
        buffer = buffer_lib.add(buffer, _numbered(3, 3))  # 5 is in slot 0, after slot 4
        np.testing.assert_array_equal(newest(buffer, 3).reward, jnp.array([3.0, 4.0, 5.0]))
        window = newest(buffer, 5)
        np.testing.assert_array_equal(window.reward, jnp.array([1.0, 2, 3, 4, 5]))
        _assert_consistent(window)
        np.testing.assert_array_equal(buffer_lib.newest_indices(buffer, 3), jnp.array([3, 4, 0]))


if __name__ == "__main__":
    absltest.main()
