"""Batched evaluation: the work queue (``lanes``), alone or split over two devices, runs
the same episodes as the vmapped loop, every one of them once, and refuses a bad lane or
device count (the split's tests, marked ``two_devices``, run on two CPU devices in a child
process: ``test_two_devices.py``)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from robust_options import envs
from robust_options.envs import sets
from robust_options.evaluate import evaluate_grid

ENV = envs.make("CartPole")
# Five pole lengths: episodes from a few steps (random actions, long poles fall slowly
# but short ones fast) to the cap of 40, so lanes finish at very different times.
GRID = sets.grid(envs.CartPoleParams(max_steps_in_episode=40), length=(0.5, 1, 2, 3, 5)).params


def random_policy(key, obs):
    del obs
    return jax.random.bernoulli(key).astype(jnp.int32)


def balancing_policy(key, obs):  # push towards the pole's lean: every episode to the cap
    del key
    return (obs[2] + obs[3] > 0).astype(jnp.int32)


@pytest.mark.parametrize(
    ("policy", "distinct_lengths"), [(random_policy, 10), (balancing_policy, 1)]
)
@pytest.mark.parametrize("lanes", [1, 3, 16, 49])
def test_the_queue_runs_the_same_episodes(policy, distinct_lengths, lanes):
    key = jax.random.key(3)
    run = jax.jit(lambda k, n: evaluate_grid(ENV, policy, GRID, k, 10, lanes=n), static_argnums=1)
    returns, lengths = run(key, None)
    queued_returns, queued_lengths = run(key, lanes)
    assert queued_returns.shape == (5, 10) and queued_lengths.shape == (5, 10)
    np.testing.assert_array_equal(queued_lengths, lengths)
    np.testing.assert_array_equal(queued_returns, returns)
    assert (lengths >= 1).all() and (lengths <= 40).all()
    assert len(np.unique(lengths)) >= distinct_lengths


def test_the_queue_runs_under_vmap_with_each_rows_own_episodes():
    keys = jax.random.split(jax.random.key(4), 3)
    f = jax.vmap(lambda k: evaluate_grid(ENV, random_policy, GRID, k, 6, lanes=4)[1])
    g = jax.vmap(lambda k: evaluate_grid(ENV, random_policy, GRID, k, 6)[1])
    np.testing.assert_array_equal(jax.jit(f)(keys), jax.jit(g)(keys))


@pytest.mark.parametrize("lanes", [0, -2])
def test_bad_lanes_are_refused(lanes):
    with pytest.raises(ValueError, match=f"lanes must be >= 1 or None, got {lanes}"):
        evaluate_grid(ENV, random_policy, GRID, jax.random.key(0), 2, lanes=lanes)


# 10 episodes over 2 devices: 5 each; 9: 5 and 4 (the second device's last position is
# past the episodes). Lanes from one per device to more than its share.
@pytest.mark.two_devices
@pytest.mark.parametrize("num_episodes", [10, 9])
@pytest.mark.parametrize("lanes", [2, 7, 30, 49])
def test_the_queue_split_over_devices_runs_the_same_episodes(num_episodes, lanes):
    key = jax.random.key(5)
    reference = jax.jit(lambda k: evaluate_grid(ENV, random_policy, GRID, k, num_episodes))
    returns, lengths = reference(key)
    split = jax.jit(lambda k: evaluate_grid(ENV, random_policy, GRID, k, num_episodes,
                                            lanes=lanes, devices=2))  # fmt: skip
    split_returns, split_lengths = split(key)
    np.testing.assert_array_equal(split_lengths, lengths)
    np.testing.assert_array_equal(split_returns, returns)


@pytest.mark.two_devices
def test_the_split_queue_runs_under_vmap_with_each_rows_own_episodes():
    keys = jax.random.split(jax.random.key(6), 3)
    f = jax.vmap(lambda k: evaluate_grid(ENV, random_policy, GRID, k, 6, lanes=4, devices=2)[1])
    g = jax.vmap(lambda k: evaluate_grid(ENV, random_policy, GRID, k, 6)[1])
    np.testing.assert_array_equal(jax.jit(f)(keys), jax.jit(g)(keys))


@pytest.mark.parametrize("devices", [0, -1, 2.0, True, 99])
def test_bad_device_counts_are_refused(devices):
    expected = rf"devices must be an integer in \[1, \d+\].*got {devices!r}"
    with pytest.raises(ValueError, match=expected):
        evaluate_grid(ENV, random_policy, GRID, jax.random.key(0), 2, lanes=4, devices=devices)
