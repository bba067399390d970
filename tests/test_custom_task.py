"""A task defined outside the package (examples/mountain_car.py) trains, sweeps and is
searched through the command-line tools, with no edit to the library."""

import json
import sys

import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.envs.classic_control.mountain_car import MountainCarEnv

import eval_sweep
import hparam_search
import train
from robust_options import envs
from robust_options.envs import sets

PLUGIN = "examples.mountain_car"
TINY = [
    "--plugins", PLUGIN, "--tasks", "MountainCar", "--total-episodes", "none",
    "--max-steps", "200", "--chunk-steps", "100", "--buffer-size", "256", "--batch-size", "8",
    "--learning-starts", "50", "--exploration-steps", "100", "--hidden-size", "16",
]  # fmt: skip


@pytest.fixture
def plugin(monkeypatch):
    """The example module freshly imported, its task removed from the registries again
    after the test (other tests check the registry's contents). The registries are
    restored in place: every module holds the same two dicts (envs.registry's)."""
    registries = (envs.REGISTRY, envs.TASKS)
    before = [dict(r) for r in registries]
    monkeypatch.delitem(sys.modules, PLUGIN, raising=False)
    module = __import__(PLUGIN, fromlist=["TASK"])
    yield module
    sys.modules.pop(PLUGIN, None)
    for registry, contents in zip(registries, before, strict=True):
        registry.clear()
        registry.update(contents)


def test_one_step_matches_gymnasium_at_random_states_actions_and_params(plugin):
    rng = np.random.default_rng(0)
    env = envs.make("MountainCar")
    clipped = walls = goals = 0
    for _ in range(300):
        params = env.default_params.replace(
            force=rng.uniform(0.0005, 0.002),
            gravity=rng.uniform(0.0015, 0.0035),
            max_speed=rng.uniform(0.03, 0.07),
        )
        s = np.array([rng.uniform(-1.25, 0.55), rng.uniform(-0.07, 0.07)])
        a = int(rng.integers(3))
        gym = MountainCarEnv()
        gym.force, gym.gravity, gym.max_speed = (
            float(params.force),
            float(params.gravity),
            float(params.max_speed),
        )
        gym.reset(seed=0)
        gym.state = s.copy()
        gym_obs, gym_reward, gym_done, _, _ = gym.step(a)
        ours = env.transition(jnp.asarray(s, jnp.float32), jnp.asarray(a), params)
        np.testing.assert_allclose(np.asarray(ours), gym_obs, rtol=1e-5, atol=1e-6)
        assert bool(env.is_terminal(ours, params)) == gym_done
        assert float(env.reward(ours, gym_done, params)) == gym_reward
        clipped += abs(gym_obs[1]) >= gym.max_speed - 1e-9
        walls += gym_obs[0] <= gym.min_position
        goals += gym_done
    assert clipped > 10 and walls > 3 and goals > 3, (clipped, walls, goals)


def test_register_refuses_a_second_class_under_a_taken_name(plugin):
    class Impostor(plugin.MountainCar):
        pass

    with pytest.raises(ValueError, match="'MountainCar' is already registered"):
        envs.register(Impostor, plugin.TASK)
    envs.register(plugin.MountainCar, plugin.TASK)  # the same pair again: a no-op


def test_an_unimportable_plugin_is_refused_by_name(plugin, tmp_path, capsys):
    argv = ["--plugins", "no_such_module_xyz", "--tasks", "CartPole", "--out", str(tmp_path / "r")]
    assert train.main(argv) != 0
    assert "no_such_module_xyz" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_the_task_trains_sweeps_and_is_searched_from_the_command_line(plugin, tmp_path):
    run = tmp_path / "run"
    argv = [*TINY, "--algo", "dr-worst", "--seeds", "1", "--out", str(run), "--eval-episodes", "2"]
    assert train.main(argv) == 0
    config = json.loads((run / "config.json").read_text())
    assert config["config"]["plugins"] == [PLUGIN]
    saved = sets.load(run / "uncertainty" / "MountainCar.json")
    np.testing.assert_allclose(saved.values["force"], [0.001, 0.0007, 0.00085, 0.00115, 0.0013])

    # A fresh process would know nothing of the task: the run's config brings it back.
    envs.REGISTRY.pop("MountainCar"), envs.TASKS.pop("MountainCar")
    sys.modules.pop(PLUGIN)
    out = tmp_path / "sweep"
    assert eval_sweep.main([str(run), "--episodes", "2", "--out", str(out)]) == 0
    rows = (out / "sweep.csv").read_text().splitlines()
    header = rows[0].split(",")
    forces = {float(r.split(",")[header.index("force")]) for r in rows[1:]}
    assert forces == set(plugin.TASK.grid)
    # Each row holds the 2 episodes asked for: a return is minus an episode's length, at
    # most the plugin's 200 steps, and the mean lies halfway between the two episodes'.
    cap = int(plugin.MountainCarParams().max_steps_in_episode)
    for row in rows[1:]:
        cell = dict(zip(header, row.split(","), strict=True))
        low, high, mean = (float(cell[k]) for k in ("min_return", "max_return", "mean_return"))
        assert int(cell["episodes"]) == 2 and low.is_integer() and high.is_integer()
        assert -cap <= low <= high <= -1 and mean == (low + high) / 2

    search = tmp_path / "search"
    flags = [*TINY, "--algo", "dr", "--space", "learning_rate=1e-3", "--method", "grid",
             "--seeds", "1", "--episodes", "2", "--out", str(search)]  # fmt: skip
    assert hparam_search.main(flags) == 0
    best = json.loads((search / "best_config.json").read_text())
    assert best["tasks"] == ["MountainCar"] and best["plugins"] == [PLUGIN]
    assert f"--plugins {PLUGIN}" in (search / "best_config.args").read_text()


def test_a_set_from_a_saved_json_file_is_what_the_config_holds_and_trains_on(plugin, tmp_path):
    from robust_options import algorithms

    nominal = envs.make("MountainCar").default_params
    saved = sets.from_values(nominal, force=[0.001, 0.0006], gravity=[0.0025, 0.003])
    path = tmp_path / "set.json"
    saved.save(path)
    overrides = {"plugins": (PLUGIN,), "tasks": ("MountainCar",)}
    algorithm = algorithms.make_train(
        "rodqn", {**overrides, "uncertainty": (f"MountainCar={path}",)}
    )
    path.unlink()  # the config copied the set: the file is no longer needed
    trained_on = algorithm.sets["MountainCar"]
    assert trained_on.to_dict() == saved.to_dict()
    again = algorithms.make_train(
        "rodqn", {**overrides, "uncertainty": algorithm.config.uncertainty}
    )
    assert again.sets["MountainCar"].to_dict() == saved.to_dict()
    with pytest.raises(ValueError, match="holds MountainCarParams models, not CartPoleParams"):
        saved.save(tmp_path / "again.json")
        algorithms.make_train("rodqn", {"uncertainty": (f"CartPole={tmp_path / 'again.json'}",)})
