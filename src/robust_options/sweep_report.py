"""Robustness sweeps of saved runs and their report (``eval_sweep.py``).

:func:`prepare` restores the runs (:mod:`robust_options.saved_runs`) and reads what a sweep
is given: its grids, a per-setting reference table (:func:`read_reference`, written by
``experiments/oracle.py``) and a reference run. :func:`sweep_runs` sweeps every run on each
grid (:func:`robust_options.sweep.evaluate_run`) and, with a reference run, the regret
against it (:func:`regrets_against_run`). :func:`write` puts the report into a directory:
``sweep.csv`` (:func:`tidy` rows, :func:`with_reference`'s columns added), ``summary.csv``
and ``summary.md`` (:func:`markdown_table`) and the :func:`figures`.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from robust_options import envs, plots, sweep
from robust_options.envs import GRID_DECIMALS  # grid values are keyed at this rounding
from robust_options.saved_runs import Restored, restore_reference_run, restore_runs

Reference = dict[str, tuple[str, dict[float, float]]]  # task -> (field, {value: mean return})
Log = Callable[[str], None] | None  # progress lines (None: silent)


def read_reference(path: str) -> Reference:
    """``task -> (field, {value: mean return})`` from an ``experiments/oracle.py`` table; a
    ``ValueError`` names ``path`` as ``--reference`` where it is not one."""
    try:
        with open(path) as f:
            tasks = json.load(f)["tasks"]
        return {
            task: (
                t["field"],
                dict(zip(map(float, t["values"]), map(float, t["mean"]), strict=True)),
            )
            for task, t in tasks.items()
        }
    except (OSError, KeyError, TypeError, ValueError) as err:
        raise ValueError(f"--reference {path} is not a reference table ({err!r})") from None


def with_reference(rows: list[dict], reference: Reference) -> list[dict]:
    """``rows`` plus, where a row's 1-D setting is in the reference, its reference return
    and the row's mean return as a fraction of it (of its distance from the worst return
    where returns are negative: ``fraction = ref / mean`` for Acrobot's step costs)."""
    out = []
    for row in rows:
        field, table = reference.get(row["task"], (None, {}))
        value = row.get(field)
        ref = table.get(round(float(value), GRID_DECIMALS)) if value not in (None, "") else None
        if ref is None:
            out.append(row)
            continue
        mean = row["mean_return"]
        fraction = mean / ref if ref > 0 else ref / mean
        out.append({**row, "reference_return": ref, "fraction_of_reference": fraction})
    return out


@dataclasses.dataclass(frozen=True)
class Plan:
    """What a sweep runs on, every input read and checked before anything is swept.

    Attributes:
      restored: agent -> its run, restored.
      grids: ``(task, axes)`` pairs (:func:`robust_options.sweep.parse_grid`); ``None``:
        each task's paper grid.
      reference: the per-setting reference table (:func:`read_reference`), or ``None``.
      reference_run: the reference run, restored, or ``None``.
    """

    restored: dict[str, Restored]
    grids: list[tuple[str, dict[str, np.ndarray]]] | None
    reference: Reference | None
    reference_run: Restored | None


def prepare(
    runs: Sequence[str],
    *,
    plugins: Sequence[str] = (),
    grids: Sequence[str] | None = None,
    reference: str | None = None,
    reference_run: str | None = None,
) -> Plan:
    """The :class:`Plan` of a sweep of ``runs``: the ``reference`` table read, the runs
    restored after the ``plugins``, the ``grids`` specs parsed (after the plugins, which may
    register their tasks) and the ``reference_run`` restored and checked to have learned
    every task to be swept, in that order; raises ``ValueError`` or ``FileNotFoundError``."""
    table = read_reference(reference) if reference else None
    restored = restore_runs(runs, plugins)
    parsed = [sweep.parse_grid(g) for g in grids] if grids else None
    return Plan(restored, parsed, table, restore_reference_run(reference_run, restored, parsed))


@dataclasses.dataclass(frozen=True)
class Swept:
    """A sweep's results.

    Attributes:
      table: the summary, a row per agent and task (:func:`robust_options.sweep.summary`,
        and :func:`robust_options.sweep.regret_summary` where a reference run was swept).
      sweeps: agent -> its sweeps, a task each.
      regrets: task -> the agents' regret against the reference run (empty without one).
      rows: every agent's rows per (seed, setting) (:func:`tidy`); none where no run
        learned a task of the grids.
    """

    table: list[dict[str, Any]]
    sweeps: dict[str, list[sweep.TaskSweep]]
    regrets: dict[str, sweep.Regret]
    rows: list[dict[str, Any]]


def sweep_runs(
    plan: Plan, *, episodes: int, seed: int = 0, max_batch: int = 1 << 18, log: Log = None
) -> Swept:
    """Every run of ``plan`` on each grid of a task it learned (default: the paper's),
    ``episodes`` per setting from the key ``seed`` (common to all), at most ``max_batch`` in
    one compiled call; with a reference run, the regret against it
    (:func:`regrets_against_run`). Each sweep's grid mean is logged as it finishes."""
    table, sweeps = [], {}
    for agent, (algorithm, state, _) in plan.restored.items():
        task_grids = plan.grids or [(t, sweep.paper_grid(t)) for t in algorithm.tasks]
        sweeps[agent] = []
        for task, axes in task_grids:
            if task not in algorithm.tasks:
                continue
            s = sweep.evaluate_run(
                algorithm, state, task, axes, episodes=episodes, seed=seed, max_batch=max_batch
            )
            sweeps[agent].append(s)
            table.append({"agent": agent, "task": task, **sweep.summary(s, seed)})
            _log(log, f"{agent} on {task}: {table[-1]['grid_mean']:.1f} mean over the grid")
    regrets = {}
    if plan.reference_run is not None:
        regrets = regrets_against_run(
            plan.reference_run, sweeps, episodes=episodes, seed=seed, max_batch=max_batch, log=log
        )
    for row in table:
        if row["task"] in regrets:
            row.update(sweep.regret_summary(regrets[row["task"]].per_agent[row["agent"]]))
    return Swept(table, sweeps, regrets, tidy(plan.restored, sweeps, regrets))


def regrets_against_run(
    reference_run: Restored,
    sweeps: dict[str, list[sweep.TaskSweep]],
    *,
    episodes: int,
    seed: int = 0,
    max_batch: int = 1 << 18,
    log: Log = None,
) -> dict[str, sweep.Regret]:
    """``task -> regret`` of every swept agent against the reference run (restored), itself
    swept on each task's grid with the same episodes (``episodes``, ``seed``: those the
    agents were swept with). Logs the reference's grid mean and the largest regret."""
    algorithm, state, _ = reference_run
    by_task: dict[str, dict[str, sweep.TaskSweep]] = {}
    for agent, task_sweeps in sweeps.items():
        for s in task_sweeps:
            by_task.setdefault(s.task, {})[agent] = s
    regrets = {}
    for task, agents in by_task.items():
        axes = next(iter(agents.values())).axes
        reference = sweep.evaluate_run(
            algorithm, state, task, axes, episodes=episodes, seed=seed, max_batch=max_batch
        )
        regrets[task] = sweep.regret(agents, reference)
        worst = max(agents, key=lambda a: regrets[task].per_agent[a].mean(axis=0).max())
        _log(
            log,
            f"reference run on {task}: {reference.returns.mean():.1f} mean over the grid; "
            f"largest regret {regrets[task].per_agent[worst].mean(axis=0).max():.1f} "
            f"({worst})",
        )
    return regrets


def _log(log: Log, line: str) -> None:
    if log is not None:
        log(line)


def tidy(
    restored: dict[str, Restored],
    sweeps: dict[str, list[sweep.TaskSweep]],
    regrets: dict[str, sweep.Regret],
) -> list[dict]:
    """Every agent's rows per (seed, setting) (:func:`robust_options.sweep.tidy_rows`), with
    the columns ``reference_run_return``, ``best_return`` and ``regret`` where a reference
    run was swept on the task."""
    rows = []
    for agent, (_, _, record) in restored.items():
        for s in sweeps[agent]:
            r, extra = regrets.get(s.task), None
            if r is not None:
                shape = r.per_agent[agent].shape
                extra = {
                    "reference_run_return": np.broadcast_to(r.reference, shape),
                    "best_return": np.broadcast_to(r.best, shape),
                    "regret": r.per_agent[agent],
                }
            rows += sweep.tidy_rows(agent, record["algo"], s, extra)
    return rows


def write_csv(path: str, rows: list[dict]) -> None:
    """``rows`` as a CSV at ``path``, a column per key of any row (in first-seen order)."""
    fields = list(dict.fromkeys(k for row in rows for k in row))
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)


def markdown_table(rows: list[dict]) -> str:
    """The summary ``rows`` (:attr:`Swept.table`) as a markdown table: floats to 3
    significant figures, the IQM's interval as ``[lo, hi]``, the regret columns where any
    row has them."""
    columns = [
        "agent",
        "task",
        "nominal_return",
        "grid_mean",
        "worst_case",
        "cvar_10",
        "solved_fraction",
        "iqm",
        "iqm_95_ci",
        "seeds",
    ]
    columns += [c for c in ("max_regret", "worst_seed_regret") if any(c in r for r in rows)]
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for r in rows:
        cells = {
            "max_regret": "",
            "worst_seed_regret": "",
            **r,
            "iqm_95_ci": f"[{r['iqm_ci_low']:.1f}, {r['iqm_ci_high']:.1f}]",
        }
        lines.append(
            "| "
            + " | ".join(
                f"{cells[c]:.3g}" if isinstance(cells[c], float) else str(cells[c]) for c in columns
            )
            + " |"
        )
    return "\n".join(lines) + "\n"


def episode_steps(restored: dict[str, Restored]) -> dict[str, dict[str, int]]:
    """``agent -> task -> episode length`` of the nominal model each run was swept around."""
    return {
        agent: {
            task: int(np.max(s.nominal.max_steps_in_episode)) for task, s in algorithm.sets.items()
        }
        for agent, (algorithm, _, _) in restored.items()
    }


def return_range(s: sweep.TaskSweep, steps: int) -> tuple[float, float]:
    """The span of a sweep's returns: its task's over the longest episode of the grid (the
    run's ``steps`` unless the grid varies ``max_steps_in_episode``)."""
    longest = max([steps, *s.settings.get("max_steps_in_episode", [])])
    return envs.TASKS[s.task].return_range(int(longest))


def figures(
    out: str,
    sweeps: dict[str, list[sweep.TaskSweep]],
    reference: Reference | None = None,
    steps: dict[str, dict[str, int]] | None = None,
) -> None:
    """Return against the field for 1-D grids (every agent in one figure), a heatmap per
    agent for 2-D grids; value axes span the task's return range over ``steps`` (``agent
    -> task -> episode length``; default: each task's default params)."""
    by_task: dict[tuple[str, tuple[str, ...]], dict[str, sweep.TaskSweep]] = {}
    for agent, task_sweeps in sweeps.items():
        for s in task_sweeps:
            by_task.setdefault((s.task, tuple(s.axes)), {})[agent] = s
    for (task, fields), agents in by_task.items():
        spec = envs.TASKS[task]
        default = int(envs.make(task).default_params.max_steps_in_episode)
        ranges = {
            a: return_range(s, (steps or {}).get(a, {}).get(task, default))
            for a, s in agents.items()
        }
        episodes = {s.returns.shape[2] for s in agents.values()}
        per = f" over {episodes.pop()} episodes" if len(episodes) == 1 else ""
        if len(fields) == 1:
            curves = {a: (s.settings[fields[0]], s.returns.mean(axis=2)) for a, s in agents.items()}
            path = os.path.join(out, f"{task}_{fields[0]}.png")
            field, table = (reference or {}).get(task, (None, {}))
            line = None
            if field == fields[0] and table:
                line = (np.array(list(table)), np.array(list(table.values())), "oracle")
            span = (min(r[0] for r in ranges.values()), max(r[1] for r in ranges.values()))
            plots.sweep_curves(
                curves,
                plots.axis_label(spec, fields[0]),
                task,
                path,
                span,
                ylabel=f"mean return{per}",
                solved=spec.solved,
                reference=line,
            )
        elif len(fields) == 2:
            labels = (plots.axis_label(spec, fields[0]), plots.axis_label(spec, fields[1]))
            for agent, s in agents.items():
                shape = (len(s.axes[fields[0]]), len(s.axes[fields[1]]))
                values = s.returns.mean(axis=(0, 2)).reshape(shape)
                path = os.path.join(out, f"{task}_{fields[0]}_x_{fields[1]}_{agent}.png")
                seeds = s.returns.shape[0]
                plots.sweep_heatmap(
                    s.axes[fields[0]],
                    s.axes[fields[1]],
                    values,
                    labels,
                    f"{task}: {agent}",
                    path,
                    ranges[agent],
                    solved=spec.solved,
                    colorbar_label=f"mean return{per}, {seeds} seeds",
                )


def write(out: str, plan: Plan, swept: Swept) -> None:
    """Writes into the directory ``out`` ``sweep.csv`` (the rows, with the reference table's
    columns), ``summary.csv`` and ``summary.md`` (the table) and the :func:`figures`."""
    write_csv(os.path.join(out, "sweep.csv"), with_reference(swept.rows, plan.reference or {}))
    write_csv(os.path.join(out, "summary.csv"), swept.table)
    with open(os.path.join(out, "summary.md"), "w") as f:
        f.write(markdown_table(swept.table))
    figures(out, swept.sweeps, plan.reference, episode_steps(plan.restored))
