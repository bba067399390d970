"""The parts of the deep agents: config validation, network layout, replay buffer."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import agent_of

from robust_options import deep
from robust_options.deep import replay
from robust_options.deep.network import QNetwork, pad_observation
from robust_options.envs import uncertainty


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"learning_rate": -1e-3}, "learning_rate"),
        ({"learning_rate": float("nan")}, "learning_rate"),
        ({"batch_size": 128, "buffer_size": 32}, "batch_size"),
        ({"batch_size": 63}, "batch_size"),
        ({"num_models": 0}, "num_models"),
        ({"algo": "ppo"}, "algo"),
        ({"tasks": ("CartPole", "Pendulum")}, "tasks"),
        ({"tasks": ()}, "tasks"),
        ({"gamma": 1.5}, "gamma"),
        ({"max_steps": 1000, "chunk_steps": 300}, "max_steps"),
        ({"total_episodes": 3001}, "total_episodes"),
        ({"target_tau": 0.0}, "target_tau"),
        ({"epsilon_end": -0.1}, "epsilon_end"),
        ({"train_every": 0}, "train_every"),
    ],
)
def test_bad_config_values_fail_naming_the_field(changes, field):
    with pytest.raises(ValueError, match=rf"^{field} must be .*got"):
        deep.DQNConfig(**changes)


def test_the_paper_budget_is_one_field():
    config = deep.DQNConfig(total_episodes=3000)
    assert deep.make_train(config, config.uncertainty_sets()).episodes_per_task == 1500


def test_make_train_rejects_a_set_of_the_wrong_environment():
    config = deep.DQNConfig()
    swapped = tuple(reversed(config.uncertainty_sets()))
    with pytest.raises(ValueError, match="uncertainty_sets must be a set of CartPoleParams"):
        deep.make_train(config, swapped)


def test_algorithms_are_switches_of_one_code_path():
    heads = {a: agent_of(deep.DQNConfig(algo=a)).network.num_heads for a in deep.ALGORITHMS}
    assert heads == {"dqn": 1, "odqn": 2, "rodqn": 2, "soft-robust": 2, "dr": 2}
    assert {a: s.target for a, s in deep.ALGORITHMS.items()} == {
        "dqn": "nominal",
        "odqn": "nominal",
        "rodqn": "min",
        "soft-robust": "mean",
        "dr": "nominal",
    }
    assert [a for a, s in deep.ALGORITHMS.items() if s.randomise] == ["dr"]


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
    assert q0.shape == (3, 2) and not np.allclose(q0, q1)  # distinct heads, distinct values
    # One trunk pass for several groups gives each group's own head's values.
    groups = [obs, obs[:2], obs[None]]
    for heads in ([0, 1, 0], [1, 1, 1]):
        got = net.apply({"params": params}, groups, heads, method=QNetwork.grouped)
        for g, h, q in zip(groups, heads, got, strict=True):
            np.testing.assert_allclose(q, net.apply({"params": params}, g, h), rtol=1e-6)
    stacked = net.apply({"params": params}, [obs, obs[::-1]], [0, 1], method=QNetwork.grouped)
    np.testing.assert_allclose(stacked[0], q0, rtol=1e-6)
    np.testing.assert_allclose(stacked[1], q1[::-1], rtol=1e-6)


def test_observations_share_one_input_layout_without_a_task_flag():
    cart = jnp.array([0.5, -0.25, 0.125, 2.0])
    np.testing.assert_array_equal(pad_observation(cart, 6), [0.5, -0.25, 0.125, 2.0, 0.0, 0.0])
    acro = jnp.arange(6.0)
    np.testing.assert_array_equal(pad_observation(acro, 6), acro)  # no extra task units
    assert agent_of(deep.DQNConfig(algo="dqn")).input_size == 6
    with pytest.raises(ValueError, match="exceeds"):
        pad_observation(jnp.zeros(7), 6)


def test_uncertainty_sets_come_from_the_config():
    sets = deep.DQNConfig(num_models=3, uncertainty_seed=4).uncertainty_sets()
    assert [len(u) for u in sets] == [4, 4]  # the nominal model and 3 samples
    expected = uncertainty.paper_set("CartPole", 4, 3).values["length"]
    np.testing.assert_array_equal(sets[0].values["length"], expected)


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
    assert batch["x"].shape == (2, 200, 2)
    assert set(np.unique(batch["a"][0])) == {2, 3, 4}
    assert set(np.unique(batch["a"][1])) == {10, 11}  # never the empty third row
