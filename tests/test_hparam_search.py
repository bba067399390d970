"""Hyperparameter search: vmapped configs, sharding, resume, bad spaces, outputs; of the
deep family and of the actor-critic family (deep ROPI)."""

import csv
import dataclasses
import json
import os
import subprocess
import sys
import textwrap

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hparam_search
import train
from robust_options import actor_critic, algorithms, envs, qlearning, search
from robust_options import config as cfg
from robust_options.evaluate import evaluate_grid
from robust_options.search import driver, ranking

TINY = dict(
    tasks=("CartPole",),
    total_episodes=None,
    max_steps=200,
    chunk_steps=100,
    buffer_size=256,
    batch_size=8,
    learning_starts=50,
    exploration_steps=100,
    hidden_size=16,
)
TINY_FLAGS = [
    "--tasks", "CartPole", "--total-episodes", "none", "--max-steps", "200",
    "--chunk-steps", "100", "--buffer-size", "256", "--batch-size", "8",
    "--learning-starts", "50", "--exploration-steps", "100", "--hidden-size", "16",
    "--grid", "CartPole:length=0.5/2", "--episodes", "2", "--seeds", "2",
]  # fmt: skip


def tiny(**changes) -> qlearning.DQNConfig:
    return qlearning.DQNConfig(**{**TINY, "algo": "rodqn", **changes})


def variants() -> list[qlearning.DQNConfig]:
    """The base config and one that differs from it in every traced field."""
    changed = dict(learning_rate=1e-3, gamma=0.95, epsilon_end=0.2, exploration_steps=60)
    changed |= dict(target_tau=0.1, huber_delta=1.0, max_grad_norm=0.5, adam_eps=1e-5)
    changed |= dict(cvar_alpha=0.3, contamination=0.2, worst_model_rate=0.7, acting_model=1)
    assert set(changed) | {"epsilon_start"} == set(qlearning.TRACED)
    return [tiny(), tiny(epsilon_start=0.5, **changed)]


def assert_runs_equal(batched, metrics, i, alone, alone_metrics):
    np.testing.assert_array_equal(batched.buffer.data.action[i], alone.buffer.data.action)
    mine = jax.tree.map(lambda x: x[i], batched.params)
    chex.assert_trees_all_close(mine, alone.params, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(metrics["loss"][i], alone_metrics["loss"], rtol=1e-5)
    np.testing.assert_array_equal(metrics["episodes"][i], alone_metrics["episodes"])


def test_vmapped_configs_equal_the_same_configs_run_one_by_one():
    # Budgets of 6 episodes: the runs also stop acting at different steps.
    configs = [dataclasses.replace(c, total_episodes=6) for c in variants()]
    agent = dataclasses.replace(
        qlearning.make_dqn(configs[0], configs[0].uncertainty_sets()), axis_name="runs"
    )  # DQN.shared
    keys = jax.random.split(jax.random.key(4), len(configs))
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *(c.hyperparams() for c in configs))
    state, metrics = jax.jit(jax.vmap(agent.train, axis_name="runs"))(keys, stacked)
    finished = []
    for i, config in enumerate(configs):
        alone = jax.jit(qlearning.make_dqn(config, config.uncertainty_sets()).train)(keys[i])
        assert_runs_equal(state, metrics, i, *alone)
        finished.append(int(alone[0].step))
    assert len(set(finished)) == len(configs) and min(finished) < 200, finished
    assert not np.allclose(metrics["loss"][0], metrics["loss"][1])  # the values mattered


SHARDED = textwrap.dedent(
    """
    import jax, numpy as np
    from robust_options import algorithms, search
    from robust_options.search import members
    import test_hparam_search as t
    assert jax.device_count() == 4
    configs = t.variants()
    agent = algorithms.family_of(configs[0].algo).make_train(configs[0], search.AXIS)
    member = search.member_fn(agent, search.Evaluation({"CartPole": {"length": [0.5, 2.0]}}, 2, 0))
    keys = np.asarray(jax.random.key_data(jax.random.split(jax.random.key(1), 2)))
    hps = agent.stack(configs)
    on_device = []  # what each call computed, before it is copied to the host
    real_to_host = members.to_host
    members.to_host = lambda tree: on_device.append(tree) or real_to_host(tree)
    one = search.run_members(member, keys, hps)
    four = search.run_members(member, keys, hps, jax.devices())
    for name in one:
        np.testing.assert_array_equal(one[name], four[name])
    single, sharded = on_device
    for name, x in sharded.items():  # every device computed its own member
        assert x.sharding.device_set == set(jax.devices()), (name, x.sharding)
        shards = x.addressable_shards
        assert sorted(s.device.id for s in shards) == [0, 1, 2, 3], (name, x.sharding)
        assert [s.data.shape[0] for s in shards] == [1, 1, 1, 1], (name, x.sharding)
        assert len(single[name].sharding.device_set) == 1
    devices = set().union(*(x.sharding.device_set for x in sharded.values()))
    print("sharded equals unsharded", one["CartPole"].shape, "on", len(devices), "devices")
    """
)


def test_sharded_over_four_cpu_devices_equals_unsharded():
    env = {
        **os.environ,
        "XLA_FLAGS": "--xla_force_host_platform_device_count=4",
        "PYTHONPATH": os.pathsep.join([os.path.dirname(__file__), *sys.path]),
    }
    done = subprocess.run(
        [sys.executable, "-c", SHARDED], env=env, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-3000:]
    # 2 runs padded to 4, one per device
    assert "sharded equals unsharded (2, 3, 2) on 4 devices" in done.stdout


def test_the_objective_of_two_tasks_with_a_diverged_seed_by_hand():
    """Three configs x two seeds x (nominal + 2 settings) x two episodes, on both tasks.

    Config 1's seed 1 diverged, and both of config 2's (their returns are a falling pole
    and a timed-out swing-up); their returns still count. CartPole alone ranks config 1
    first, Acrobot alone config 0: the ranking is the tasks' mean.
    """
    cartpole = np.array(
        [
            [  # config 0: seed x (nominal, setting 1, setting 2) x episode
                [[200, 200], [100, 120], [60, 80]],
                [[150, 170], [140, 160], [0, 20]],
            ],
            [
                [[200, 200], [200, 200], [180, 200]],
                [[9, 9], [9, 9], [9, 9]],  # diverged
            ],
            np.full((2, 3, 2), 9),  # config 2: both seeds diverged
        ],
        np.float64,
    )
    acrobot = np.array(
        [
            [
                [[-100, -120], [-100, -200], [-500, -500]],
                [[-80, -100], [-150, -250], [-300, -400]],
            ],
            [
                [[-90, -110], [-100, -100], [-200, -200]],
                [[-500, -500], [-500, -500], [-500, -500]],  # diverged
            ],
            np.full((2, 3, 2), -500),
        ],
        np.float64,
    )
    results = {
        "CartPole": cartpole,
        "Acrobot": acrobot,
        "diverged": np.array([[False, False], [False, True], [True, True]]),
    }
    spans = {"CartPole": search.return_range("CartPole", 200), "Acrobot": (-500.0, 0.0)}
    assert spans["CartPole"] == (0.0, 200.0)
    assert search.return_range("Acrobot", 500) == (-500.0, 0.0)
    values = [{"learning_rate": 2.5e-4}, {"learning_rate": 1e-3}, {"learning_rate": 1.0}]
    rows = search.summarise(values, results, spans)
    # Per config and task, by hand: setting means per seed, their mean over seeds (the
    # curve), and everything from those.
    #   config 0 CartPole: seeds (110, 70), (150, 10): grid mean 85, curve (130, 40),
    #     seed means 90, 80 (sd 5, IQM of two: 85), worst episode 0, nominal 180.
    #   config 0 Acrobot: (-150, -500), (-200, -350): grid mean -300, curve (-175, -425),
    #     seed means -325, -275 (sd 25), worst episode -500, nominal -100.
    #   config 1 CartPole: (200, 190), (9, 9): grid mean 102, curve (104.5, 99.5),
    #     seed means 195, 9 (sd 93), worst 9, nominal 104.5.
    #   config 1 Acrobot: (-100, -200), (-500, -500): grid mean -325, curve (-300, -350),
    #     seed means -150, -500 (sd 175), worst -500, nominal -300.
    #   config 2: 9 and -500 everywhere, sd 0.
    # Scores: grid mean scaled by the span, worst scores the curve's minimum scaled:
    #   config 0: CartPole 85/200 = 0.425, 40/200 = 0.2; Acrobot 200/500 = 0.4, 75/500 = 0.15
    #   config 1: CartPole 102/200 = 0.51, 99.5/200 = 0.4975; Acrobot 0.35, 150/500 = 0.3
    expected = [
        {
            "rank": 1,
            "config": 1,
            "is_base": False,
            "learning_rate": 1e-3,
            "objective": (0.51 + 0.35) / 2,
            "worst_score": (0.4975 + 0.3) / 2,
            **task_row("CartPole", 104.5, 102.0, 93.0, 99.5, 9.0, 102.0),
            **task_row("Acrobot", -300.0, -325.0, 175.0, -350.0, -500.0, -325.0),
            "diverged_seeds": 1,
        },
        {
            "rank": 2,
            "config": 0,
            "is_base": True,
            "learning_rate": 2.5e-4,
            "objective": (0.425 + 0.4) / 2,
            "worst_score": (0.2 + 0.15) / 2,
            **task_row("CartPole", 180.0, 85.0, 5.0, 40.0, 0.0, 85.0),
            **task_row("Acrobot", -100.0, -300.0, 25.0, -425.0, -500.0, -300.0),
            "diverged_seeds": 0,
        },
        {
            "rank": 3,
            "config": 2,
            "is_base": False,
            "learning_rate": 1.0,
            "objective": (9 / 200 + 0.0) / 2,
            "worst_score": (9 / 200 + 0.0) / 2,
            **task_row("CartPole", 9.0, 9.0, 0.0, 9.0, 9.0, 9.0),
            **task_row("Acrobot", -500.0, -500.0, 0.0, -500.0, -500.0, -500.0),
            "diverged_seeds": 2,
        },
    ]
    assert [list(r) for r in rows] == [list(r) for r in expected]  # the columns, in order
    assert rows == [pytest.approx(r, rel=1e-12, abs=1e-12) for r in expected]


def task_row(task, nominal, grid_mean, seed_std, worst, cvar, iqm):
    names = ["nominal", "grid_mean", "grid_mean_seed_std", "worst_case", "cvar_10", "iqm"]
    values = [nominal, grid_mean, seed_std, worst, cvar, iqm]
    return {f"{task}/{n}": v for n, v in zip(names, values, strict=True)}


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A 3-config search run one config per call: (its directory, the CLI's return code)."""
    out = tmp_path_factory.mktemp("search") / "s"
    argv = [*TINY_FLAGS, "--space", "learning_rate=1e-3,5e-3", "--method", "grid"]
    argv += ["--max-configs-per-call", "1", "--out", str(out)]
    return out, argv, hparam_search.main(argv)


def test_resume_runs_only_the_chunks_a_kill_lost(finished, monkeypatch, capsys):
    out, argv, code = finished
    assert code == 0
    chunks = sorted(os.listdir(out / "chunks"))
    assert chunks == ["configs_00000.npz", "configs_00001.npz", "configs_00002.npz"]
    with open(out / search.RESULTS_CSV) as f:
        before = list(csv.DictReader(f))
    os.remove(out / "chunks" / chunks[1])  # as if killed while running config 1
    mtimes = {c: os.stat(out / "chunks" / c).st_mtime_ns for c in (chunks[0], chunks[2])}
    calls = []
    real = driver.run_members
    monkeypatch.setattr(driver, "run_members", lambda *a, **k: calls.append(1) or real(*a, **k))
    assert hparam_search.main([*argv, "--resume"]) == 0
    assert len(calls) == 1 and "2 configs done before, 1 to run" in capsys.readouterr().out
    assert {c: os.stat(out / "chunks" / c).st_mtime_ns for c in mtimes} == mtimes
    with open(out / search.RESULTS_CSV) as f:
        assert list(csv.DictReader(f)) == before  # the recomputed chunk is the same
    assert hparam_search.main(argv) == 2  # an existing search is never overwritten
    assert "already holds" in capsys.readouterr().err
    changed = [a.replace("5e-3", "2e-3") for a in argv]
    assert hparam_search.main([*changed, "--resume"]) == 2
    assert "differs" in capsys.readouterr().err


def test_the_ranked_csv_markdown_and_best_config(finished):
    out, _, _ = finished
    with open(out / search.RESULTS_CSV) as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0])[:7] == [
        "rank", "config", "is_base", "learning_rate", "objective", "worst_score", "CartPole/nominal"
    ]  # fmt: skip
    assert {
        "CartPole/grid_mean",
        "CartPole/worst_case",
        "CartPole/cvar_10",
        "diverged_seeds",
    } <= set(rows[0])
    assert [int(r["rank"]) for r in rows] == [1, 2, 3]
    assert sorted(int(r["config"]) for r in rows) == [0, 1, 2]
    assert [r["is_base"] for r in rows].count("True") == 1
    objective = [float(r["objective"]) for r in rows]
    assert objective == sorted(objective, reverse=True)
    for r in rows:  # the objective is the grid mean scaled by CartPole's return range
        assert float(r["CartPole/worst_case"]) <= float(r["CartPole/grid_mean"]) + 1e-9
        np.testing.assert_allclose(float(r["objective"]), float(r["CartPole/grid_mean"]) / 200)
    table = (out / search.RESULTS_MD).read_text()
    assert table.startswith("| rank | config | learning_rate | objective |") and "(base)" in table
    saved = json.loads((out / search.BEST_JSON).read_text())
    best = qlearning.DQNConfig(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in saved.items()}
    )
    assert best.learning_rate == float(rows[0]["learning_rate"])
    args, family = train.parse_args((out / search.BEST_ARGS).read_text().split())
    rebuilt = qlearning.DQNConfig(
        **{**cfg.overrides_from(args, family.config_cls), "algo": args.algo}
    )
    assert rebuilt == best


@pytest.mark.parametrize(
    "space, message",
    [
        ("learning_rate=log:1e-3:1e-4", "low (0.001) must be < high (0.0001)"),
        ("learning_rate=linear:0.1:0.1", "an empty range"),
        ("learning_rate=log:0:1e-3", "bounds > 0, got low 0.0"),
        ("learning_rate=", "an empty value"),
        ("learning_rate=1e-3,,1e-4", "an empty value"),
        ("learning_rate=log:1e-4:1e-3:0", "point count '0'"),
        ("learning_rate=fast", "'fast' is not a number"),
        ("learning_rat=1e-3", "unknown field 'learning_rat'"),
        ("hidden_size=16,32", "'hidden_size' is static"),
        ("gamma=0.9,1.5", "gamma must be in [0, 1], got 1.5"),
    ],
)
def test_bad_search_spaces_fail_at_start_naming_the_value(space, message, tmp_path, capsys):
    out = tmp_path / "s"
    assert hparam_search.main([*TINY_FLAGS, "--space", space, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_grid_search_needs_point_counts_and_random_draws_are_seeded():
    base = tiny()
    space = search.parse_space(
        ["learning_rate=log:1e-4:1e-2", "exploration_steps=linear:10:90"], qlearning.DQNConfig
    )
    with pytest.raises(ValueError, match="grid search needs a point count"):
        search.candidates(space, "grid", 0, 0, base)
    draws = search.candidates(space, "random", 4, 3, base)
    assert draws == search.candidates(space, "random", 4, 3, base) and len(draws) == 5
    assert draws[0] == {"learning_rate": base.learning_rate, "exploration_steps": 100}
    assert all(isinstance(d["exploration_steps"], int) for d in draws)  # ints stay ints
    assert all(1e-4 <= d["learning_rate"] <= 1e-2 for d in draws[1:])
    space = search.parse_space(["gamma=0.9,0.95", "target_tau=log:0.01:1:3"], qlearning.DQNConfig)
    grid = search.candidates(space, "grid", 0, 0, base)
    assert len(grid) == 1 + 6 and grid[1] == {"gamma": 0.9, "target_tau": 0.01}
    assert dataclasses.replace(base, **grid[-1]).target_tau == 1.0


def test_space_files_in_toml_and_json_read_as_the_cli_syntax(tmp_path):
    (tmp_path / "space.toml").write_text(
        'learning_rate = "log:1e-4:1e-3:3"\ngamma = [0.98, 0.99]\n'
    )
    (tmp_path / "space.json").write_text(
        '{"learning_rate": "log:1e-4:1e-3:3", "gamma": [0.98, 0.99]}'
    )
    cli = search.parse_space(
        ["learning_rate=log:1e-4:1e-3:3", "gamma=0.98,0.99"], qlearning.DQNConfig
    )
    assert search.load_space(tmp_path / "space.toml", qlearning.DQNConfig) == cli
    assert search.load_space(tmp_path / "space.json", qlearning.DQNConfig) == cli
    (tmp_path / "bad.json").write_text('{"gamma": []}')
    with pytest.raises(ValueError, match=r"gamma=\[\]: an empty list"):
        search.load_space(tmp_path / "bad.json", qlearning.DQNConfig)


def test_a_cost_task_scores_by_its_negative_return_range():
    """Pendulum's reward per step is its largest cost, negated: returns span [-16.27 T, 0]."""
    per_step = envs.TASKS["Pendulum"].reward_per_step
    assert per_step < 0 and ranking.REWARD_PER_STEP["Pendulum"] == per_step
    lo, hi = search.return_range("Pendulum", 200)
    assert (lo, hi) == (200 * per_step, 0.0) and lo == pytest.approx(-3254.7, abs=0.1)
    # one config x one seed x (nominal + 2 settings) x 2 episodes; the worst setting -2000
    returns = np.array([[[[-150.0, -250.0], [-300.0, -500.0], [-1800.0, -2200.0]]]])
    results = {"Pendulum": returns, "diverged": np.array([[False]])}
    (row,) = search.summarise([{"learning_rate": 1e-3}], results, {"Pendulum": (lo, hi)})
    assert row["Pendulum/nominal"] == -200.0 and row["Pendulum/grid_mean"] == -1200.0
    assert row["objective"] == pytest.approx((-1200.0 - lo) / -lo)  # 0.631
    assert row["worst_score"] == pytest.approx((-2000.0 - lo) / -lo)  # 0.386
    assert 0 < row["worst_score"] < row["objective"] < 1


AC_FLAGS = [
    "--algo", "deep-ropi", "--tasks", "CartPole", "--max-steps", "256", "--num-envs", "4",
    "--num-steps", "32", "--num-epochs", "1", "--num-minibatches", "2", "--hidden-size", "16",
    "--grid", "CartPole:length=0.5/2", "--episodes", "2", "--seeds", "1",
]  # fmt: skip


def ac_config(saved: dict) -> actor_critic.ACConfig:
    """An ``ACConfig`` saved as JSON (its tuples made lists)."""
    return actor_critic.ACConfig(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in saved.items()}
    )


@pytest.fixture(scope="module")
def ac_search(tmp_path_factory):
    """A tiny deep-ROPI search, 2 configs (the base and learning_rate 1e-3) x 1 seed in one
    call: (its directory, its flags, the CLI's return code)."""
    out = tmp_path_factory.mktemp("ac_search") / "s"
    argv = [*AC_FLAGS, "--space", "learning_rate=1e-3", "--method", "grid", "--out", str(out)]
    return out, argv, hparam_search.main(argv)


def test_an_actor_critic_search_ranks_resumes_and_its_best_config_trains(
    ac_search, tmp_path, capsys
):
    out, argv, code = ac_search
    assert code == 0
    with open(out / search.RESULTS_CSV) as f:
        rows = list(csv.DictReader(f))
    assert [int(r["rank"]) for r in rows] == [1, 2]
    assert {float(r["learning_rate"]) for r in rows} == {2.5e-4, 1e-3}
    objective = [float(r["objective"]) for r in rows]
    assert objective == sorted(objective, reverse=True)
    for r in rows:
        np.testing.assert_allclose(float(r["objective"]), float(r["CartPole/grid_mean"]) / 200)
    done = search.load_chunks(out)
    assert not np.array_equal(done[0]["CartPole"], done[1]["CartPole"])  # the value mattered
    saved = json.loads((out / search.BEST_JSON).read_text())
    best = ac_config(saved)
    assert best.algo == "deep-ropi" and best.learning_rate == float(rows[0]["learning_rate"])
    flags = (out / search.BEST_ARGS).read_text().split()
    args, family = train.parse_args(flags)
    assert family.config_cls is actor_critic.ACConfig
    overrides = cfg.overrides_from(args, family.config_cls)
    assert family.config_cls(**{**overrides, "algo": args.algo}) == best
    run = tmp_path / "run"
    assert train.main([*flags, "--seeds", "1", "--eval-episodes", "2", "--out", str(run)]) == 0
    # train.py's seed 0 is the search's, its evaluation key 0 the search's: the same run
    nominal = json.loads((run / "evaluation.json").read_text())["CartPole"]["mean"]
    np.testing.assert_allclose(nominal, float(rows[0]["CartPole/nominal"]), rtol=1e-6)
    capsys.readouterr()
    assert hparam_search.main([*argv, "--resume"]) == 0  # every chunk saved: nothing runs
    assert "2 configs done before, 0 to run" in capsys.readouterr().out
    with open(out / search.RESULTS_CSV) as f:
        assert list(csv.DictReader(f)) == rows
    assert hparam_search.main([*argv, "--hidden-size", "8", "--resume"]) == 2
    assert "differs" in capsys.readouterr().err


def test_an_actor_critic_member_equals_a_plain_run_of_its_config(ac_search):
    """Config 1 reached the vmapped members as a stacked learning rate; a plain
    ``make_train(config).train(key)`` of it, evaluated alike, gives the same returns."""
    out, _, code = ac_search
    assert code == 0
    record = json.loads((out / "config.json").read_text())
    base = ac_config(record["base"])
    config = dataclasses.replace(base, **record["candidates"][1])
    assert config.learning_rate == 1e-3 != base.learning_rate
    algorithm = algorithms.family_of(config.algo).make_train(config)
    evaluation = search.Evaluation(record["grids"], record["episodes"], record["eval_seed"])
    settings = search.settings_of(algorithm, "CartPole", evaluation)

    def alone(key):
        state, metrics = algorithm.train(key)
        policy = algorithm.policy(state, 0)
        key = jax.random.key(evaluation.seed)
        returns = evaluate_grid(algorithm.envs[0], policy, settings, key, evaluation.episodes)[0]
        return returns, jnp.any(metrics["nonfinite_loss"])

    returns, diverged = jax.jit(alone)(jax.random.split(jax.random.key(record["seed"]), 1)[0])
    member = search.load_chunks(out)[1]  # (seeds, 1 + settings, episodes)
    np.testing.assert_allclose(member["CartPole"][0], returns)
    assert member["diverged"][0] == diverged == False  # noqa: E712


@pytest.mark.parametrize(
    "algo, space, message",
    [
        ("ppo", "exploration_steps=10,20", "unknown field 'exploration_steps' of ACConfig"),
        ("deep-ropi", "num_envs=4,8", "'num_envs' is static"),
        ("ppo", "clip_eps=-0.1", "clip_eps must be a finite number >= 0, got -0.1"),
        ("rodqn", "ent_coef=0,0.01", "unknown field 'ent_coef' of DQNConfig"),
    ],
)
def test_each_family_searches_only_its_own_traced_fields(algo, space, message, tmp_path, capsys):
    out = tmp_path / "s"
    flags = AC_FLAGS[2:] if algo != "rodqn" else TINY_FLAGS
    assert hparam_search.main(["--algo", algo, *flags, "--space", space, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize(
    "config",
    [
        tiny(schedule="alternate", dueling=True, uncertainty_kind="even", learning_rate=3e-4),
        actor_critic.ACConfig(
            algo="epopt",
            tasks=("Pendulum", "CartPole"),
            activation="relu",
            anneal_lr=False,
            normalize_observations=True,
            uncertainty=("Pendulum:m=0.5~2,l=0.5~1.5",),
            ent_coef=0.0,
            learning_rate=1 / 3,
        ),
    ],
    ids=["deep", "actor-critic"],
)
def test_best_config_args_rebuild_a_config_of_either_family(config):
    """Strings, bools, tuples and floats (exactly) as ``train.py`` reads them."""
    args, family = train.parse_args(search.train_args(config, config.algo))
    assert family.config_cls is type(config)
    assert (
        family.config_cls(**{**cfg.overrides_from(args, type(config)), "algo": args.algo}) == config
    )
