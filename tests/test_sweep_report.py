"""The library behind ``eval_sweep.py``: the sweep's report (robust_options.sweep_report),
the saved runs it restores (robust_options.saved_runs) and the audit's driver
(robust_options.audit_runs), on hand-built sweeps and runs with known numbers."""

from __future__ import annotations

import csv
import types

import numpy as np
import pytest

from robust_options import audit, audit_runs, envs, saved_runs, sweep, sweep_report

LENGTHS = np.array([0.5, 2.0])
# (seeds, settings, episodes): per-setting means seed 0 [150, 300], seed 1 [50, 200].
AGENT = np.array([[[100.0, 200.0], [300.0, 300.0]], [[50.0, 50.0], [100.0, 300.0]]])
# One seed, per-setting means [200, 100].
REFERENCE = np.array([[[200.0, 200.0], [100.0, 100.0]]])


def length_sweep(returns, nominal=None):
    """A CartPole sweep of ``returns`` over LENGTHS (nominal returns default 190)."""
    nominal = np.full(returns.shape[::2], 190.0) if nominal is None else nominal
    return sweep.TaskSweep("CartPole", {"length": LENGTHS}, {"length": LENGTHS}, returns, nominal)


def fake_run(algo="asap", tasks=("CartPole",)):
    """A restored run as ``algorithms.restore`` gives it: ``(algorithm, state, record)``."""
    nominal = envs.make("CartPole").default_params
    sets = {t: types.SimpleNamespace(nominal=nominal) for t in tasks}
    return types.SimpleNamespace(tasks=tuple(tasks), sets=sets), None, {"algo": algo}


def test_agent_names_are_base_names_unless_they_collide():
    runs = ["runs/a/dqn", "other/dqn/", "runs/ppo"]
    assert saved_runs.agent_names(runs) == ["runs/a/dqn", "other/dqn", "ppo"]


def test_a_reference_run_must_have_learned_every_task_swept(monkeypatch):
    monkeypatch.setattr(saved_runs.algorithms, "restore", lambda run: fake_run("ref"))
    restored = {"a": fake_run(tasks=("CartPole", "Acrobot"))}
    assert saved_runs.restore_reference_run(None, restored, None) is None
    grids = [("CartPole", {"length": LENGTHS})]
    assert saved_runs.restore_reference_run("runs/ref", restored, grids)[2] == {"algo": "ref"}
    with pytest.raises(ValueError, match=r"--reference-run runs/ref learned \['CartPole'\], "
                                         r"not \['Acrobot'\]"):  # fmt: skip
        saved_runs.restore_reference_run("runs/ref", restored, None)


def swept_against_reference(monkeypatch):
    """``sweep_runs`` of one agent on LENGTHS against a reference run, evaluate_run faked."""
    runs = {"agent": AGENT, "reference": REFERENCE}
    monkeypatch.setattr(
        sweep, "evaluate_run", lambda algorithm, *a, **kw: length_sweep(runs[algorithm.name])
    )
    agent, reference = fake_run("asap"), fake_run("universal")
    agent[0].name, reference[0].name = "agent", "reference"
    plan = sweep_report.Plan({"a": agent}, [("CartPole", {"length": LENGTHS})], None, reference)
    lines = []
    return plan, sweep_report.sweep_runs(plan, episodes=2, log=lines.append), lines


def test_sweep_runs_summarises_each_agent_and_its_regret_against_the_reference(monkeypatch):
    _, swept, lines = swept_against_reference(monkeypatch)
    [row] = swept.table
    assert {k: row[k] for k in ("agent", "task", "seeds")} == {
        "agent": "a", "task": "CartPole", "seeds": 2}  # fmt: skip
    assert row["nominal_return"] == 190.0 and row["grid_mean"] == 175.0
    assert row["worst_case"] == 100.0  # the per-setting means over seeds are [100, 250]
    assert row["solved_fraction"] == 0.5  # CartPole is solved at 195
    # best = max(reference [200, 100], agent [100, 250]) = [200, 250]; regret per seed
    # [50, -50] and [150, 50]; over seeds [100, 0].
    assert row["max_regret"] == 100.0 and row["worst_seed_regret"] == 150.0
    np.testing.assert_array_equal(swept.regrets["CartPole"].best, [200.0, 250.0])
    assert lines == [
        "a on CartPole: 175.0 mean over the grid",
        "reference run on CartPole: 150.0 mean over the grid; largest regret 100.0 (a)",
    ]


def test_tidy_rows_carry_the_reference_runs_return_the_best_and_the_regret(monkeypatch):
    plan, swept, _ = swept_against_reference(monkeypatch)
    rows = swept.rows
    assert rows == sweep_report.tidy(plan.restored, swept.sweeps, swept.regrets)
    assert [(r["seed"], r["length"]) for r in rows] == [(0, 0.5), (0, 2.0), (1, 0.5), (1, 2.0)]
    assert {r["agent"] for r in rows} == {"a"} and {r["algo"] for r in rows} == {"asap"}
    assert [r["mean_return"] for r in rows] == [150.0, 300.0, 50.0, 200.0]
    assert [r["min_return"] for r in rows] == [100.0, 300.0, 50.0, 100.0]
    assert [r["std_return"] for r in rows] == [50.0, 0.0, 0.0, 100.0]
    assert [r["reference_run_return"] for r in rows] == [200.0, 100.0, 200.0, 100.0]
    assert [r["best_return"] for r in rows] == [200.0, 250.0, 200.0, 250.0]
    assert [r["regret"] for r in rows] == [50.0, -50.0, 150.0, 50.0]
    plain = sweep_report.tidy(plan.restored, swept.sweeps, {})
    assert [r["mean_return"] for r in plain] == [150.0, 300.0, 50.0, 200.0]
    assert "regret" not in plain[0] and "best_return" not in plain[0]


def test_sweep_runs_skips_tasks_a_run_did_not_learn(monkeypatch):
    monkeypatch.setattr(sweep, "evaluate_run", lambda *a, **kw: pytest.fail("swept"))
    plan = sweep_report.Plan({"a": fake_run()}, [("Acrobot", {})], None, None)
    swept = sweep_report.sweep_runs(plan, episodes=2)
    assert swept.table == [] and swept.rows == [] and swept.sweeps == {"a": []}


def test_markdown_table_rounds_floats_and_adds_regret_columns_where_any_row_has_them():
    row = {"agent": "a", "task": "CartPole", "nominal_return": 190.0, "grid_mean": 175.0,
           "worst_case": 100.0, "cvar_10": 62.5, "solved_fraction": 0.5, "iqm": 175.0,
           "iqm_ci_low": 100.04, "iqm_ci_high": 249.96, "seeds": 2}  # fmt: skip
    header = ("| agent | task | nominal_return | grid_mean | worst_case | cvar_10 | "
              "solved_fraction | iqm | iqm_95_ci | seeds |")  # fmt: skip
    line = "| a | CartPole | 190 | 175 | 100 | 62.5 | 0.5 | 175 | [100.0, 250.0] | 2 |"
    assert sweep_report.markdown_table([row]) == f"{header}\n|{'---|' * 10}\n{line}\n"
    regret = {**row, "agent": "b", "max_regret": 100.0, "worst_seed_regret": 150.0}
    got = sweep_report.markdown_table([row, regret]).splitlines()
    assert got[0] == header + " max_regret | worst_seed_regret |"
    assert got[2] == line + "  |  |" and got[3].endswith(" | 2 | 100 | 150 |")


def test_write_csv_has_a_column_for_every_key_of_any_row(tmp_path):
    path = str(tmp_path / "t.csv")
    sweep_report.write_csv(path, [{"a": 1, "b": 2.5}, {"a": 3, "c": "x"}])
    with open(path, newline="") as f:
        assert list(csv.reader(f)) == [["a", "b", "c"], ["1", "2.5", ""], ["3", "", "x"]]


def test_episode_steps_are_each_runs_nominal_episode_lengths():
    algorithm, state, record = fake_run(tasks=("CartPole",))
    algorithm.sets["CartPole"] = types.SimpleNamespace(
        nominal=envs.make("CartPole").default_params.replace(max_steps_in_episode=321)
    )
    assert sweep_report.episode_steps({"a": (algorithm, state, record)}) == {"a": {"CartPole": 321}}


def test_write_puts_the_rows_tables_and_figures_into_the_directory(monkeypatch, tmp_path):
    plan, swept, _ = swept_against_reference(monkeypatch)
    plan = sweep_report.Plan(
        plan.restored, plan.grids, {"CartPole": ("length", {2.0: 400.0})}, None
    )
    sweep_report.write(str(tmp_path), plan, swept)
    with open(tmp_path / "sweep.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["regret"] for r in rows] == ["50.0", "-50.0", "150.0", "50.0"]
    assert [r["reference_return"] for r in rows] == ["", "400.0", "", "400.0"]
    assert [r["fraction_of_reference"] for r in rows] == ["", "0.75", "", "0.5"]
    with open(tmp_path / "summary.csv", newline="") as f:
        [summary] = list(csv.DictReader(f))
    assert float(summary["grid_mean"]) == 175.0 and float(summary["max_regret"]) == 100.0
    assert (tmp_path / "summary.md").read_text() == sweep_report.markdown_table(swept.table)
    assert (tmp_path / "CartPole_length.png").stat().st_size > 0


def test_audit_runs_audits_every_job_with_the_counts_and_prefixes_its_log(monkeypatch):
    monkeypatch.setattr(audit_runs, "restore_runs", lambda runs, plugins: {
        "a": fake_run(), "b": fake_run(tasks=("Acrobot",))})  # fmt: skip
    plan = audit_runs.prepare(["runs/a", "runs/b"], ["CartPole:length=0.5~2"])
    assert [(agent, task) for agent, task, _ in plan.jobs] == [("a", "CartPole")]
    [(_, _, box)] = plan.jobs
    assert box.fields == ("length",) and list(box.lows) == [0.5] and list(box.highs) == [2.0]
    assert plan.reference is None
    calls = []

    def audit_run(algorithm, state, task, box, **kw):
        kw["log"]("searched")
        calls.append((task, kw))
        return "audited"

    monkeypatch.setattr(audit, "audit_run", audit_run)
    lines = []
    got = audit_runs.audit_runs(plan, episodes=7, halve=True, seed=3, log=lines.append, budget=5)
    assert got == {"CartPole": {"a": "audited"}} and lines == ["a on CartPole: searched"]
    [(task, kw)] = calls
    assert (
        task == "CartPole" and kw["budget"] == 5 and kw["fresh_episodes"] == 7 and kw["seed"] == 3
    )
    assert kw["tie_mass"] == audit.TIE_MASS and kw["reference"] is None
    assert kw["search_episodes"] == audit.SEARCH_EPISODES and kw["lanes"] == audit.LANES
    with pytest.raises(TypeError, match="unknown counts"):
        audit_runs.audit_runs(plan, episodes=7, budgets=5)
