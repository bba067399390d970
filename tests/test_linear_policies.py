"""Coarse features and the ASAP policy: one-hot cells, partitions that sum to 1, exact scores."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from robust_options.linear import policies
from robust_options.linear.features import CoarseFeatures, partition_features

THETA = 12 * 2 * math.pi / 360


def option_probs(params, psi):
    """``p_beta(. | x)``, the probability of executing each option."""
    return jnp.exp(policies.log_partition_probs(params.beta, psi))


def test_coarse_features_are_one_hot_over_the_product_of_bins():
    features = CoarseFeatures()
    assert features.size == 40
    rng = np.random.default_rng(0)
    x = rng.uniform([-3, -4, -0.3, -3], [3, 4, 0.3, 3], size=(500, 4)).astype(np.float32)
    phi = np.asarray(jax.jit(jax.vmap(features))(jnp.asarray(x)))
    assert phi.shape == (500, 40)
    np.testing.assert_array_equal(phi.sum(1), 1.0)
    assert set(np.unique(phi)) == {0.0, 1.0}
    # brute force: theta cut into 8 equal bins over +-12 degrees, theta_dot into 5 over +-2
    theta_bin = np.clip(np.floor((x[:, 2] + THETA) / (2 * THETA) * 8), 0, 7)
    dot_bin = np.clip(np.floor((x[:, 3] + 2.0) / 4.0 * 5), 0, 4)
    np.testing.assert_array_equal(phi.argmax(1), theta_bin * 5 + dot_bin)
    # x and x_dot have one bin each: they never change the cell
    moved = x.copy()
    moved[:, :2] = rng.uniform(-10, 10, size=(500, 2))
    np.testing.assert_array_equal(jax.jit(jax.vmap(features))(jnp.asarray(moved)), phi)


def test_partition_features_rescale_and_append_a_bias():
    psi = partition_features(jnp.array([2.4, -3.0, THETA, 1.0], jnp.float32))
    np.testing.assert_allclose(psi, [1.0, -1.0, 1.0, 0.5, 1.0], rtol=1e-6)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"bins": (1, 0, 8, 5)}, "bins"),
        ({"bins": (1, 1, 8)}, "bin_lows"),
        ({"bin_highs": (1.0, 1.0, -1.0, 1.0)}, "bin_highs"),
    ],
)
def test_bad_features_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        CoarseFeatures(**kwargs)


def random_policy(key, k, psi_dim=5, num_actions=3, scale=2.0):
    return policies.init_params(key, k, psi_dim, num_actions, scale)


@pytest.mark.parametrize("k", [0, 1, 2, 3])
def test_partition_and_action_probabilities_sum_to_one(k):
    keys = jax.random.split(jax.random.key(k), 20)
    psi = jax.random.normal(jax.random.key(99), (20, 5))
    params = jax.vmap(random_policy, in_axes=(0, None))(keys, k)
    p, pi = jax.jit(jax.vmap(lambda q, x: (option_probs(q, x), policies.action_probs(q, x))))(
        params, psi
    )
    assert p.shape == (20, 2**k) and pi.shape == (20, 3)
    np.testing.assert_allclose(p.sum(-1), 1.0, rtol=1e-5)
    np.testing.assert_allclose(pi.sum(-1), 1.0, rtol=1e-5)
    assert (p >= 0).all() and (pi >= 0).all()


def test_partition_is_the_product_of_hyperplane_sigmoids():
    params = random_policy(jax.random.key(0), 2)
    psi = jnp.array([0.3, -1.0, 0.5, 2.0, 1.0])
    s = np.asarray(jax.nn.sigmoid(params.beta @ psi))
    p, pi = jax.jit(lambda q, x: (option_probs(q, x), policies.action_probs(q, x)))(params, psi)
    # option i has bits (b_0, b_1) = (i & 1, i >> 1)
    expected = [(1 - s[0]) * (1 - s[1]), s[0] * (1 - s[1]), (1 - s[0]) * s[1], s[0] * s[1]]
    np.testing.assert_allclose(p, expected, rtol=1e-5)
    xi = np.asarray(jax.nn.softmax(params.chi, axis=-1))
    np.testing.assert_allclose(pi, np.asarray(expected) @ xi, rtol=1e-5)


def test_without_hyperplanes_the_policy_ignores_the_state():
    params = random_policy(jax.random.key(1), 0)
    psi = jax.random.normal(jax.random.key(2), (10, 5))
    pi = jax.jit(jax.vmap(policies.action_probs, in_axes=(None, 0)))(params, psi)
    np.testing.assert_allclose(
        pi, np.broadcast_to(jax.nn.softmax(params.chi[0]), pi.shape), rtol=1e-6
    )


def autodiff_score(params, psi, a):
    return jax.grad(lambda p: policies.log_action_probs(p, psi)[a])(params)


def every_action(score):
    """``score`` for a batch of (params, psi) and each of 3 actions: leaves ``(3, batch, ...)``."""
    per_action = jax.vmap(score, in_axes=(None, None, 0))
    return jax.jit(jax.vmap(per_action, in_axes=(0, 0, None), out_axes=1))


@pytest.mark.parametrize("k", [0, 1, 3])
def test_closed_form_score_equals_autodiff(k):
    keys = jax.random.split(jax.random.key(k), 8)
    params = jax.vmap(random_policy, in_axes=(0, None))(keys, k)
    psi = jax.random.normal(jax.random.key(100 + k), (8, 5))
    actions = jnp.arange(3)
    closed = every_action(policies.grad_log_prob)(params, psi, actions)
    exact = every_action(autodiff_score)(params, psi, actions)
    for got, want in zip(jax.tree.leaves(closed), jax.tree.leaves(exact), strict=True):
        assert got.shape == want.shape
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6)
    assert k == 0 or np.abs(closed.beta).max() > 1e-2  # the hyperplanes do get a gradient


def test_score_stays_finite_for_a_nearly_deterministic_policy():
    params = random_policy(jax.random.key(3), 1, scale=60.0)
    psi = jnp.array([1.0, -2.0, 3.0, 0.5, 1.0])
    pi = jax.jit(policies.action_probs)(params, psi)
    rare = int(jnp.argmin(pi))
    assert pi[rare] < 1e-12  # the least likely action is numerically impossible
    score = jax.jit(policies.grad_log_prob)(params, psi, jnp.int32(rare))
    assert all(np.isfinite(leaf).all() for leaf in jax.tree.leaves(score))


def test_sampling_follows_the_action_probabilities():
    params = random_policy(jax.random.key(4), 1, num_actions=2, scale=1.0)
    psi = jnp.array([0.2, 0.1, -0.4, 0.3, 1.0])
    draws = jax.jit(jax.vmap(policies.sample_action, in_axes=(0, None, None)))(
        jax.random.split(jax.random.key(5), 4000), params, psi
    )
    freq = np.bincount(np.asarray(draws), minlength=2) / 4000
    np.testing.assert_allclose(freq, policies.action_probs(params, psi), atol=0.03)
    assert policies.greedy_action(params, psi) == jnp.argmax(policies.action_probs(params, psi))


def test_partition_plot_colours_each_side_of_the_hyperplane(tmp_path):
    from robust_options.linear.figures import partition_plot, push_right_probability

    # one hyperplane theta / s + theta_dot / s' = 0; option 1 (theta side) pushes right
    policy = policies.AsapParams(
        beta=jnp.array([[0.0, 0.0, 20.0, 20.0, 0.0]]), chi=jnp.array([[9.0, -9.0], [-9.0, 9.0]])
    )
    theta, theta_dot = np.array([-0.2, 0.05, 0.2]), np.array([-1.5, 0.0, 1.5])
    prob = push_right_probability(policy, theta, theta_dot)
    z = 20.0 * (theta[None, :] / THETA + theta_dot[:, None] / 2.0)  # rows: theta_dot
    right = 1 / (1 + np.exp(-18.0))
    expected = right / (1 + np.exp(-z)) + (1 - right) / (1 + np.exp(z))
    np.testing.assert_allclose(prob, expected, rtol=1e-4, atol=1e-6)
    partition_plot([policy], ["test"], tmp_path / "partition.png")
    assert (tmp_path / "partition.png").stat().st_size > 1000
