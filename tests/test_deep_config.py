"""The deep agents' config: validation, algorithm switches, traced fields, the CLI."""

import dataclasses
import json
import sys

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import agent_of, small_two_models

import train
from robust_options import algorithms, qlearning
from robust_options import config as cfg
from robust_options.envs import sets as model_sets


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
        ({"max_steps": 1001, "chunk_steps": 500, "num_envs": 2}, "max_steps"),
        ({"total_episodes": 3001}, "total_episodes"),
        ({"target_tau": 0.0}, "target_tau"),
        ({"epsilon_end": -0.1}, "epsilon_end"),
        ({"train_every": 0}, "train_every"),
    ],
)
def test_bad_config_values_fail_naming_the_field(changes, field):
    with pytest.raises(ValueError, match=rf"^{field} must be .*got"):
        qlearning.DQNConfig(**changes)


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"num_envs": 0}, "num_envs"),
        ({"num_envs": 3, "chunk_steps": 40}, "chunk_steps"),
        ({"num_envs": 400, "chunk_steps": 400, "max_steps": 400}, "num_envs"),
        ({"updates_per_step": 0}, "updates_per_step"),
        ({"dueling": "yes"}, "dueling"),
        ({"double_dqn": 1}, "double_dqn"),
    ],
)
def test_bad_feature_values_fail_naming_the_field(changes, field):
    with pytest.raises(ValueError, match=rf"^{field} must be .*got"):
        small_two_models(**changes)


@pytest.mark.parametrize(
    "max_steps, chunk_steps, num_envs, chunks, last",
    [
        (150_000, 15_000, 1, 10, 15_000),  # divides: the chunks asked for, nothing said
        (20_000, 15_000, 1, 2, 5_000),  # the last chunk shorter
        (20_003, 15_000, 1, 2, 5_003),  # a prime: refused before, now its last chunk
        (12_345, 15_000, 1, 1, 12_345),  # less than a chunk: one chunk
        (1_000, 300, 4, 4, 100),  # multiples of num_envs
    ],
)
def test_a_run_is_chunks_of_chunk_steps_and_the_last_may_be_shorter(
    max_steps, chunk_steps, num_envs, chunks, last
):
    config = qlearning.DQNConfig(
        "odqn", max_steps=max_steps, chunk_steps=chunk_steps, num_envs=num_envs
    )
    assert config.num_chunks == chunks and config.chunk_length == min(chunk_steps, max_steps)
    assert (chunks - 1) * config.chunk_length + last == max_steps
    assert config.total_scan_steps * num_envs == max_steps
    if last == config.chunk_length:
        assert config.notes() == ()
    else:
        (note,) = config.notes()
        assert f"{chunks} chunks of {chunk_steps} env steps per task, the last of {last}" in note
    # What train.py builds, and what a resume rebuilds from the saved config.json.
    argv = ["--algo", "odqn", "--max-steps", str(max_steps), "--chunk-steps", str(chunk_steps),
            "--num-envs", str(num_envs)]  # fmt: skip
    args, family = train.parse_args(argv)
    algorithm = algorithms.make_train("odqn", cfg.overrides_from(args, family.config_cls))
    assert algorithm.num_chunks == config.num_chunks and algorithm.config == config
    saved = json.loads(json.dumps(dataclasses.asdict(algorithm.config)))
    assert (
        qlearning.DQNConfig(**algorithms.from_json("odqn", saved), algo="odqn") == algorithm.config
    )


def test_the_last_shorter_chunk_steps_only_up_to_max_steps():
    """A run of 3 chunks of 40 steps, the last of 20, ends as a run of 2 chunks of 50."""
    short = small_two_models(max_steps=100, chunk_steps=40, tasks=("CartPole",))
    whole = small_two_models(max_steps=100, chunk_steps=50, tasks=("CartPole",))
    states, metrics = [], []
    for config in (short, whole):
        algorithm = algorithms.family_of("rodqn").make_train(config)
        state, m = jax.jit(algorithm.train)(jax.random.key(0))
        states.append(state)
        metrics.append(m)
    assert metrics[0]["env_steps"][:, 0].tolist() == [40, 80, 100]
    assert bool(metrics[0]["done"][-1]) and not bool(metrics[0]["done"][-2])
    chex.assert_trees_all_close(states[0].params, states[1].params, rtol=1e-6, atol=1e-7)
    assert int(states[0].step) == int(states[1].step) == 100


def test_the_paper_budget_is_one_field():
    config = qlearning.DQNConfig(total_episodes=3000)
    assert qlearning.schedule.episodes_per_task(config) == 1500


def test_make_train_rejects_a_set_of_the_wrong_environment():
    config = qlearning.DQNConfig()
    swapped = tuple(reversed(config.uncertainty_sets()))
    with pytest.raises(ValueError, match="uncertainty_sets must be a set of CartPoleParams"):
        qlearning.make_dqn(config, swapped)


def test_algorithms_are_switches_of_one_code_path():
    heads = {
        a: agent_of(qlearning.DQNConfig(algo=a)).agent.network.num_heads
        for a in qlearning.Q_ALGORITHMS
    }
    assert heads == {a: 1 if a == "dqn" else 2 for a in qlearning.Q_ALGORITHMS}
    assert {a: s.target for a, s in qlearning.Q_ALGORITHMS.items()} == {
        "dqn": "nominal",
        "odqn": "nominal",
        "rodqn": "min",
        "soft-robust": "mean",
        "dr": "nominal",
        "rodqn-cvar": "cvar",
        "rodqn-eps": "contamination",
        "rodqn-double": "double",
        "static-robust": "per-model",
        "odqn-adversary": "nominal",
        "static-robust-dr": "per-model",
        "dr-worst": "nominal",
        "oracle": "nominal",
        "static-robust-worst": "per-model",
        "universal": "nominal",
    }
    natures = {a: s.nature for a, s in qlearning.Q_ALGORITHMS.items() if s.nature != "nominal"}
    assert natures == {
        "dr": "uniform",
        "static-robust-dr": "uniform",
        "dr-worst": "worst",
        "oracle": "fixed",
        "odqn-adversary": "per-step",
        "static-robust-worst": "worst",
        "universal": "uniform",
    }


def test_defaults_keep_the_paper_agent():
    config = qlearning.DQNConfig()
    assert (config.num_envs, config.updates_per_step) == (1, 1)
    assert not config.double_dqn and not config.dueling
    trainer = qlearning.make_dqn(config, config.uncertainty_sets())
    runner = jax.jit(trainer.init)(jax.random.key(0))
    assert set(runner.params["params"]["heads"]) == {"hidden", "q"}
    assert runner.env_state.time.shape == (2,)  # one environment per task, as before


def test_uncertainty_sets_come_from_the_config():
    sets = qlearning.DQNConfig(num_models=3, uncertainty_seed=4).uncertainty_sets()
    assert [len(u) for u in sets] == [4, 4]  # the nominal model and 3 samples
    expected = model_sets.paper_set("CartPole", 4, 3).values["length"]
    np.testing.assert_array_equal(sets[0].values["length"], expected)


# Fields that set array shapes, loop lengths or code paths: they cannot be traced.
SHAPING = ("tasks", "max_steps", "chunk_steps", "num_models", "num_envs", "hidden_size",
           "buffer_size", "batch_size", "updates_per_step", "return_window")  # fmt: skip


def test_traced_fields_and_hyperparams_are_derived_from_the_field_marks():
    marked = tuple(
        f.name for f in dataclasses.fields(qlearning.DQNConfig) if f.metadata.get("traced")
    )
    assert marked == qlearning.TRACED and "learning_rate" in marked
    assert not set(SHAPING) & set(marked)
    assert tuple(f.name for f in dataclasses.fields(qlearning.Hyperparams)) == qlearning.TRACED
    config = qlearning.DQNConfig(learning_rate=1e-3, gamma=0.95, exploration_steps=7)
    hp = config.hyperparams()
    assert len(jax.tree.leaves(hp)) == len(qlearning.TRACED)  # every field a leaf, nothing else
    for name in qlearning.TRACED:
        leaf = getattr(hp, name)
        assert leaf.shape == () and leaf.dtype == jnp.float32
        assert float(leaf) == float(np.float32(getattr(config, name))), name
    stacked = algorithms.make_train("rodqn", {}).stack([config, qlearning.DQNConfig()])
    assert all(leaf.shape == (2,) for leaf in jax.tree.leaves(stacked))

    # One mark is the whole declaration of a traced field.
    @dataclasses.dataclass(frozen=True)
    class Marked:
        a: float = cfg.field(1.0, "traced", traced=True)
        b: int = cfg.field(2, "static")
        c: float = cfg.field(3.0, "traced too", traced=True)

    assert cfg.traced_fields(Marked) == ("a", "c")


def test_the_cli_has_the_feature_flags():
    flags = ["--num-envs", "10", "--updates-per-step", "5", "--double-dqn", "--dueling"]
    args, family = train.parse_args(["--algo", "dqn", *flags])
    overrides = cfg.overrides_from(args, family.config_cls)
    assert overrides == {
        "algo": "dqn",
        "num_envs": 10,
        "updates_per_step": 5,
        "double_dqn": True,
        "dueling": True,
    }


def test_switches_name_a_known_target_and_nature():
    with pytest.raises(ValueError, match="target must be one of"):
        qlearning.QSwitches(option_heads=True, target="mni")
    with pytest.raises(ValueError, match="nature must be one of"):
        qlearning.QSwitches(option_heads=True, target="min", nature="random")


def test_constructing_a_config_imports_no_plugin_and_reads_no_file(tmp_path):
    # The constructor only validates; the CLI's prepare_overrides imports and reads.
    config = qlearning.DQNConfig(plugins=("no_such_module_xyz",))
    assert "no_such_module_xyz" not in sys.modules and config.plugins == ("no_such_module_xyz",)
    with pytest.raises(ValueError, match="plugins: cannot import 'no_such_module_xyz'"):
        cfg.prepare_overrides({"plugins": ("no_such_module_xyz",)})
    path = tmp_path / "set.json"
    model_sets.paper_set("CartPole", 0, 2).save(path)
    spec = f"CartPole={path}"
    with pytest.raises(ValueError, match="an inline spec: read Task=FILE.json first"):
        qlearning.DQNConfig(uncertainty=(spec,))
    prepared = cfg.prepare_overrides({"uncertainty": (spec,)})
    path.unlink()  # the spec now holds the set itself
    held = qlearning.DQNConfig(**prepared).uncertainty_sets()[0]
    assert held.to_dict() == model_sets.paper_set("CartPole", 0, 2).to_dict()
