"""The deep agents' Q-network: shared trunk, option heads, dueling heads, input layout."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import agent_of, head_params

from robust_options import qlearning
from robust_options.qlearning.network import QNetwork, pad_observation


def test_option_heads_duplicate_the_last_hidden_and_output_layers():
    net = QNetwork(num_actions=2, num_heads=2, hidden_size=128)
    params = net.init(jax.random.key(0), jnp.zeros(6), method=QNetwork.all_heads)["params"]
    shapes = jax.tree.map(jnp.shape, params)
    assert shapes["trunk_0"]["kernel"] == (6, 128) and shapes["trunk_1"]["kernel"] == (128, 128)
    assert shapes["heads"]["hidden"]["kernel"] == (2, 128, 128)  # one layer per head
    assert shapes["heads"]["q"]["kernel"] == (2, 128, 2)
    assert set(params) == {"trunk_0", "trunk_1", "heads"}
    obs = jax.random.normal(jax.random.key(1), (3, 6))
    q0, q1 = (net.apply({"params": params}, obs, h) for h in (0, 1))
    chex.assert_shape(q0, (3, 2))
    assert not np.allclose(q0, q1)  # distinct heads, distinct values
    # One trunk pass for several groups gives each group's own head's values.
    groups = [obs, obs[:2], obs[None]]
    for heads in ([0, 1, 0], [1, 1, 1]):
        got = net.apply({"params": params}, groups, heads, method=QNetwork.grouped)
        for g, h, q in zip(groups, heads, got, strict=True):
            np.testing.assert_allclose(q, net.apply({"params": params}, g, h), rtol=1e-6)
    stacked = net.apply({"params": params}, [obs, obs[::-1]], [0, 1], method=QNetwork.grouped)
    np.testing.assert_allclose(stacked[0], q0, rtol=1e-6)
    np.testing.assert_allclose(stacked[1], q1[::-1], rtol=1e-6)


def test_dueling_heads_give_value_plus_advantage_minus_mean_advantage():
    net = QNetwork(num_actions=3, num_heads=2, hidden_size=8, dueling=True)
    obs = jax.random.normal(jax.random.key(0), (5, 6))
    variables = net.init(jax.random.key(1), obs, method=QNetwork.all_heads)
    p = jax.tree.map(np.asarray, variables["params"])
    dense = lambda x, layer: x @ layer["kernel"] + layer["bias"]
    relu = lambda x: np.maximum(x, 0.0)
    trunk = relu(dense(relu(dense(np.asarray(obs), p["trunk_0"])), p["trunk_1"]))
    for head in (0, 1):
        layers = head_params(p, head)
        assert set(layers) == {"hidden", "value", "advantage"}
        x = relu(dense(trunk, layers["hidden"]))
        value, advantage = dense(x, layers["value"]), dense(x, layers["advantage"])
        expected = value + advantage - advantage.mean(axis=-1, keepdims=True)
        got = net.apply(variables, obs, head)
        np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6)


def test_observations_share_one_input_layout_without_a_task_flag():
    cart = jnp.array([0.5, -0.25, 0.125, 2.0])
    np.testing.assert_array_equal(pad_observation(cart, 6), [0.5, -0.25, 0.125, 2.0, 0.0, 0.0])
    acro = jnp.arange(6.0)
    np.testing.assert_array_equal(pad_observation(acro, 6), acro)  # no extra task units
    assert agent_of(qlearning.DQNConfig(algo="dqn")).agent.input_size == 6
    with pytest.raises(ValueError, match="exceeds"):
        pad_observation(jnp.zeros(7), 6)
