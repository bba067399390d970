"""The deep agents' per-task replay buffer: a ring that masks, wraps and samples filled rows."""

import chex
import jax
import jax.numpy as jnp
import numpy as np

from robust_options.qlearning import replay


def test_ring_buffer_wraps_masks_and_samples_only_filled_rows():
    example = {"x": jnp.zeros(2), "a": jnp.int32(0)}
    buf = replay.init(example, num_tasks=2, capacity=3)
    for i in range(5):  # task 0 writes every step, task 1 only on the first two
        item = {"x": jnp.full((2, 2), float(i)), "a": jnp.array([i, 10 + i], jnp.int32)}
        buf = replay.extend(buf, jax.tree.map(lambda x: x[:, None], item), jnp.array([True, i < 2]))
    np.testing.assert_array_equal(buf.size, [3, 2])
    np.testing.assert_array_equal(buf.position, [2, 2])
    np.testing.assert_array_equal(buf.data["a"][0], [3, 4, 2])  # rows 0, 1 overwritten
    np.testing.assert_array_equal(buf.data["a"][1], [10, 11, 0])
    batch = replay.sample(buf, jax.random.key(0), 200)
    chex.assert_shape(batch["x"], (2, 200, 2))
    assert set(np.unique(batch["a"][0])) == {2, 3, 4}
    assert set(np.unique(batch["a"][1])) == {10, 11}  # never the empty third row


def test_replay_extend_writes_consecutive_rows_and_wraps():
    buf = replay.init(jnp.int32(0), num_tasks=2, capacity=6)
    for i in range(2):
        items = jnp.arange(8).reshape(2, 4) + 10 * i
        buf = replay.extend(buf, items, jnp.array([True, i == 0]))
    np.testing.assert_array_equal(buf.data[0], [12, 13, 2, 3, 10, 11])  # wrapped at row 6
    np.testing.assert_array_equal(buf.data[1], [4, 5, 6, 7, 0, 0])
    np.testing.assert_array_equal(buf.position, [2, 4])
    np.testing.assert_array_equal(buf.size, [6, 4])
