"""Robustness sweeps: parity with a plain loop, outputs, and bad input that writes nothing."""

import csv
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import eval_sweep
import train
from robust_options import envs, sweep, sweep_report
from robust_options.algorithm import Algorithm


def angle_feedback(key, obs):
    del key
    return (obs[2] + 0.3 * obs[3] > 0).astype(jnp.int32)


def hand_written_built(gain_per_seed):
    """A fake run whose 'state' per seed is a feedback gain (so seeds differ)."""

    def policy(state, task):
        return lambda key, obs: (obs[2] + state * obs[3] > 0).astype(jnp.int32)

    sets = {"CartPole": envs.sets.paper_set("CartPole")}
    fake = Algorithm(None, sets, lambda k, hp: None, lambda s: (s, {}), 1, policy=policy)
    return fake, jnp.asarray(gain_per_seed)


def python_loop_return(env, params, gain, episode_key):
    reset_key, _ = jax.random.split(episode_key)
    obs, state = env.reset(reset_key, params)
    total, done = 0.0, False
    while not done:
        action = int(obs[2] + gain * obs[3] > 0)
        obs, state, reward, terminated, truncated = env.step_env(state, action, params)
        total += float(reward)
        done = bool(terminated) or bool(truncated)
    return total


def test_sweep_of_a_hand_written_policy_equals_a_python_loop():
    algorithm, state = hand_written_built([0.0, 0.3])
    axes = {"length": [0.5, 2.0, 5.0]}
    result = sweep.evaluate_run(algorithm, state, "CartPole", axes, episodes=4, seed=3, max_batch=5)
    assert result.returns.shape == (2, 3, 4) and result.nominal.shape == (2, 4)
    env = envs.make("CartPole")
    keys = jax.random.split(jax.random.key(3), 4)
    for s, gain in enumerate([0.0, 0.3]):
        for i, length in enumerate(axes["length"]):
            params = env.default_params.replace(length=length)
            expected = [python_loop_return(env, params, gain, k) for k in keys]
            np.testing.assert_array_equal(result.returns[s, i], expected)
        nominal = [python_loop_return(env, env.default_params, gain, k) for k in keys]
        np.testing.assert_array_equal(result.nominal[s], nominal)
    assert not np.array_equal(result.returns[0], result.returns[1])  # the seeds' policies differ


def test_chunking_does_not_change_the_result():
    algorithm, state = hand_written_built([0.1, 0.5, 1.0])
    axes = {"length": np.linspace(0.5, 5.0, 7)}
    whole = sweep.evaluate_run(algorithm, state, "CartPole", axes, episodes=3, seed=0)
    chunked = sweep.evaluate_run(
        algorithm, state, "CartPole", axes, episodes=3, seed=0, max_batch=9
    )
    np.testing.assert_array_equal(whole.returns, chunked.returns)


def test_parse_grid_products_lists_and_errors():
    task, axes = sweep.parse_grid("CartPole:length=0.5:5:10,masspole=0.1/0.2")
    assert task == "CartPole" and len(axes["length"]) == 10 and list(axes["masspole"]) == [0.1, 0.2]
    for bad, message in [
        ("Pong:length=1:2:3", "TASK one of"),
        ("CartPole", "TASK one of"),
        ("CartPole:length", "field=lo:hi:n"),
        ("CartPole:length=a:b:c", "cannot read"),
        ("CartPole:length=1:2:0", "empty"),
    ]:
        with pytest.raises(ValueError, match=message):
            sweep.parse_grid(bad)


def task_sweep(task, returns, nominal):
    """A sweep of 4 settings with the given returns (the settings' values do not matter)."""
    field = {"CartPole": "length", "Acrobot": "link_mass_1"}[task]
    settings = {field: np.array([1.0, 2.0, 3.0, 4.0])}
    return sweep.TaskSweep(task, settings, settings, np.asarray(returns, np.float64), nominal)


def test_summary_of_a_partly_solved_grid_by_hand():
    # (2 seeds, 4 settings, 3 episodes); per setting, seed 0: 200, 195, 193.33, 100 and
    # seed 1: 200, 195, 195, 30, so the curve is 200, 195, 194.17, 65: 2 of 4 settings
    # reach 195 (the threshold itself counts as solved).
    returns = [
        [[200, 200, 200], [195, 195, 195], [200, 190, 190], [100, 50, 150]],
        [[200, 200, 200], [190, 200, 195], [195, 195, 195], [20, 30, 40]],
    ]
    out = sweep.summary(
        task_sweep("CartPole", returns, np.array([[200, 200, 100], [150, 200, 200]]))
    )
    per_seed = [(200 + 195 + 580 / 3 + 100) / 4, (200 + 195 + 195 + 30) / 4]  # 172.08, 155
    assert out["solved_fraction"] == 0.5
    assert out["worst_case"] == pytest.approx(65.0)
    assert out["grid_mean"] == pytest.approx(np.mean(per_seed))
    assert out["nominal_return"] == pytest.approx(175.0)
    assert out["cvar_10"] == pytest.approx((20 + 30 + 40) / 3)  # ceil(0.1 * 24) = 3 worst
    assert out["iqm"] == pytest.approx(np.mean(per_seed))  # the IQM of two is their mean
    # Two seeds a < b: a resample's IQM is a, (a + b) / 2 or b with probability 1/4, 1/2,
    # 1/4, so its 2.5% and 97.5% percentiles are a and b.
    assert (out["iqm_ci_low"], out["iqm_ci_high"]) == pytest.approx((155.0, per_seed[0]))
    assert out["seeds"] == 2


def test_solved_fraction_uses_each_tasks_threshold():
    acrobot = [  # curve -80, -100, -100.5, -500 against Acrobot's -100: half solved
        [[-80] * 3, [-100] * 3, [-100, -101, -100], [-500] * 3],
        [[-80] * 3, [-100] * 3, [-101, -101, -100], [-500] * 3],
    ]
    assert sweep.summary(task_sweep("Acrobot", acrobot, np.zeros((2, 3))))["solved_fraction"] == 0.5
    cartpole = np.full((2, 4, 3), 150.0)
    cartpole[:, 0] = 196.0  # one setting of four above 195
    assert (
        sweep.summary(task_sweep("CartPole", cartpole, np.zeros((2, 3))))["solved_fraction"] == 0.25
    )


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "asap"
    flags = "--algo asap --seeds 2 --max-steps 2000 --chunk-steps 2000 --eval-episodes 0"
    code = train.main([*flags.split(), "--out", str(out)])
    assert code == 0
    return out


def test_cli_writes_the_csv_schema_tables_and_figures(tiny_run, tmp_path):
    out = tmp_path / "sweep"
    code = eval_sweep.main([str(tiny_run), "--episodes", "3", "--out", str(out),
                            "--grid", "CartPole:length=0.5:5:4",
                            "--grid", "CartPole:length=0.5/1,masspole=0.1/0.3"])  # fmt: skip
    assert code == 0
    with open(out / "sweep.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    expected = {"agent", "algo", "seed", "task", "length", "masspole", "mean_return",
                "std_return", "min_return", "max_return", "episodes"}  # fmt: skip
    assert set(rows[0]) == expected
    assert len(rows) == 2 * (4 + 4)  # seeds x (1-D grid + 2x2 grid)
    assert {r["agent"] for r in rows} == {"asap"} and {r["algo"] for r in rows} == {"asap"}
    summary = (out / "summary.md").read_text()
    assert "| asap | CartPole |" in summary and "iqm_95_ci" in summary
    assert (out / "CartPole_length.png").stat().st_size > 0
    assert (out / "CartPole_length_x_masspole_asap.png").stat().st_size > 0


def test_a_reference_table_adds_each_settings_reference_and_fraction(tiny_run, tmp_path):
    cartpole = {"field": "length", "values": [0.5, 2.0], "mean": [200, 160]}
    acrobot = {"field": "link_mass_1", "values": [5.5], "mean": [-126]}
    table = {"tasks": {"CartPole": cartpole, "Acrobot": acrobot}}
    path = tmp_path / "oracle.json"
    path.write_text(json.dumps(table))
    reference = sweep_report.read_reference(str(path))
    rows = [
        {"task": "CartPole", "length": 2.0, "mean_return": 120.0},
        {"task": "CartPole", "length": 3.0, "mean_return": 120.0},  # not in the table
        {"task": "Acrobot", "link_mass_1": 5.5, "mean_return": -144.0},
    ]
    got = sweep_report.with_reference(rows, reference)
    assert got[0]["reference_return"] == 160 and got[0]["fraction_of_reference"] == 0.75
    assert got[1] == rows[1]
    assert got[2]["fraction_of_reference"] == pytest.approx(126 / 144)
    out = tmp_path / "sweep"
    argv = [str(tiny_run), "--episodes", "2", "--out", str(out), "--reference", str(path)]
    assert eval_sweep.main(argv) == 0
    with open(out / "sweep.csv", newline="") as f:
        swept = {float(r["length"]): r for r in csv.DictReader(f) if r["seed"] == "0"}
    assert float(swept[0.5]["reference_return"]) == 200
    assert swept[1.0]["reference_return"] == ""  # the paper grid's 1.0 m is not in the table
    path.write_text("{}")
    with pytest.raises(ValueError, match="oracle.json is not a reference table"):
        sweep_report.read_reference(str(path))


def length_sweep(returns, values=(0.5, 1.0)):
    """A CartPole sweep of ``returns`` (seeds, settings, episodes) over lengths ``values``."""
    returns = np.asarray(returns, np.float64)
    settings = {"length": np.asarray(values, np.float64)}
    return sweep.TaskSweep("CartPole", settings, settings, returns, returns[:, 0])


def test_regret_is_the_best_mean_among_the_reference_and_the_agents_minus_each_seed():
    reference = length_sweep([[[150, 150], [100, 120]]])  # means 150, 110
    strong = length_sweep([[[200, 200], [90, 90]], [[180, 180], [70, 70]]])  # means 190, 80
    weak = length_sweep([[[100, 100], [40, 60]]])  # means 100, 50
    got = sweep.regret({"strong": strong, "weak": weak}, reference)
    np.testing.assert_array_equal(got.reference, [150, 110])
    np.testing.assert_array_equal(got.best, [190, 110])  # an agent beats the reference at 0.5
    np.testing.assert_array_equal(got.per_agent["strong"], [[-10, 20], [10, 40]])
    np.testing.assert_array_equal(got.per_agent["weak"], [[90, 60]])
    assert sweep.regret_summary(got.per_agent["strong"]) == {
        "max_regret": 30.0, "worst_seed_regret": 40.0}  # fmt: skip
    with pytest.raises(ValueError, match="weak's sweep of CartPole is not on the reference"):
        sweep.regret({"weak": length_sweep([[[1, 1], [1, 1]]], (0.5, 2.0))}, reference)


def test_a_reference_run_adds_its_return_the_best_return_and_the_regret(tiny_run, tmp_path):
    out = tmp_path / "sweep"
    argv = [str(tiny_run), "--episodes", "3", "--out", str(out), "--reference-run", str(tiny_run),
            "--grid", "CartPole:length=0.5:5:4"]  # fmt: skip
    assert eval_sweep.main(argv) == 0
    with open(out / "sweep.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    for length in {r["length"] for r in rows}:
        mine = [r for r in rows if r["length"] == length]
        seed_means = [float(r["mean_return"]) for r in mine]
        for r in mine:  # itself as the reference, on the same episodes: regret vs its mean
            assert float(r["reference_run_return"]) == pytest.approx(np.mean(seed_means))
            assert float(r["best_return"]) == float(r["reference_run_return"])
            assert float(r["regret"]) == pytest.approx(
                float(r["best_return"]) - float(r["mean_return"])
            )
    summary = (out / "summary.md").read_text()
    assert "max_regret" in summary.splitlines()[0]
    with open(out / "summary.csv", newline="") as f:
        (row,) = csv.DictReader(f)
    assert float(row["worst_seed_regret"]) >= float(row["max_regret"]) >= 0


def test_a_reference_run_must_have_learned_the_swept_tasks(tiny_run, tmp_path, capsys):
    out = tmp_path / "never"
    reference = tmp_path / "acrobot"
    flags = ("--algo dqn --tasks Acrobot --seeds 2 --total-episodes none --max-steps 100 "
             "--chunk-steps 100 --learning-starts 50 --buffer-size 100 --batch-size 8 "
             "--hidden-size 8 --eval-episodes 0")  # fmt: skip
    assert train.main([*flags.split(), "--out", str(reference)]) == 0
    argv = [str(tiny_run), "--episodes", "2", "--out", str(out), "--reference-run", str(reference)]
    assert eval_sweep.main(argv) == 2
    assert "learned ['Acrobot'], not ['CartPole']" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--grid", "CartPole:lenght=1:2:3"], "no traced field 'lenght'"),
        (["--grid", "CartPole:length=-1/2"], "length must be > 0"),
        (["--grid", "Acrobot:link_mass_1=1:2:3"], "no run learned"),
    ],
)
def test_bad_input_fails_clearly_and_writes_nothing(tiny_run, tmp_path, capsys, extra, message):
    out = tmp_path / "never"
    assert eval_sweep.main([str(tiny_run), "--episodes", "2", "--out", str(out), *extra]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".sweep-")]


def test_missing_run_directory_fails_clearly(tmp_path, capsys):
    out = tmp_path / "never"
    assert eval_sweep.main([str(tmp_path / "nope"), "--out", str(out)]) == 2
    assert "is not a run directory" in capsys.readouterr().err
    assert not out.exists()


# Run in a fresh interpreter: its argv asks for 3 devices, which an import must not read;
# main's own argv asks for 2, which main must set before jax starts.
PURE_IMPORT = """
import sys
sys.argv = ["eval_sweep.py", "--attack", "CartPole:length=1~2", "--devices", "3"]
import jax
import eval_sweep
flags = ["--attack", "CartPole:length=1~2", "--devices", "2", "--out", "never"]
assert eval_sweep.main(["no-such-run", *flags]) == 2
print(jax.device_count())
"""


def test_importing_eval_sweep_changes_nothing_and_main_sets_devices_from_its_argv(tmp_path):
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run(
        [sys.executable, "-c", PURE_IMPORT], cwd=tmp_path, env=env, capture_output=True,
        text=True, timeout=300, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.split()[-1] == "2"
    assert "is not a run directory" in done.stderr and not (tmp_path / "never").exists()
