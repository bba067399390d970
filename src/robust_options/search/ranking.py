"""Ranking a search's configs by a robust objective, and the ranked table.

The objective of a config is robust rather than nominal: per task, the mean return over
the evaluation grid (and its worst setting), scaled to [0, 1] by the task's return range,
then averaged over tasks (:func:`summarise`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from robust_options import algorithms, envs, sweep

# A view of the task specs: +1 per step (returns span [0, T]), -1 ([-T, 0]) or a cost
# task's largest cost of a step, negated (Pendulum's about -16.27: [-16.27 T, 0]).
REWARD_PER_STEP = {name: t.reward_per_step for name, t in envs.TASKS.items()}


def return_range(task: str, max_steps: int) -> tuple[float, float]:
    """The span of an episode's return: [0, T] (CartPole), [-T, 0] (Acrobot) or, for a
    cost task, [reward_per_step * T, 0] (Pendulum)."""
    return envs.TASKS[task].return_range(max_steps)


def task_summary(task: str, returns: np.ndarray, span: tuple[float, float]) -> dict[str, float]:
    """Robustness of one config on one task; ``returns`` is ``(seeds, 1 + settings, eps)``.

    The statistics are :func:`robust_options.sweep.summary`'s (the ones ``eval_sweep.py``
    reports), plus the seed spread of the grid mean and both scaled to [0, 1] by ``span``.
    """
    grid = returns[:, 1:]
    robust = sweep.summary(sweep.TaskSweep(task, {}, {}, grid, returns[:, 0]))
    lo, hi = span
    return {
        "nominal": robust["nominal_return"],
        "grid_mean": robust["grid_mean"],
        "grid_mean_seed_std": float(grid.mean(axis=(1, 2)).std()),
        "worst_case": robust["worst_case"],
        "cvar_10": robust["cvar_10"],
        "iqm": robust["iqm"],
        "score": (robust["grid_mean"] - lo) / (hi - lo),
        "worst_score": (robust["worst_case"] - lo) / (hi - lo),
    }


def summarise(
    values: Sequence[Mapping[str, Any]],
    results: Mapping[str, np.ndarray],
    spans: Mapping[str, tuple[float, float]],
) -> list[dict[str, Any]]:
    """One row per config, ranked by ``objective`` (then ``worst_score``), best first.

    ``results`` maps each task to ``(configs, seeds, 1 + settings, episodes)`` returns
    and ``diverged`` to ``(configs, seeds)``. ``objective`` is the mean over tasks of the
    grid-mean return scaled to [0, 1] by ``spans``; ``worst_score`` the same of the
    worst setting's mean return.
    """
    rows = []
    for i, v in enumerate(values):
        per_task = {t: task_summary(t, results[t][i], span) for t, span in spans.items()}
        row: dict[str, Any] = {"config": i, "is_base": i == 0, **v}
        row["objective"] = float(np.mean([s["score"] for s in per_task.values()]))
        row["worst_score"] = float(np.mean([s["worst_score"] for s in per_task.values()]))
        for task, s in per_task.items():
            row.update({f"{task}/{k}": x for k, x in s.items() if "score" not in k})
        row["diverged_seeds"] = int(np.sum(results["diverged"][i]))
        rows.append(row)
    rows.sort(key=lambda r: (-r["objective"], -r["worst_score"], r["config"]))
    return [{"rank": k + 1, **r} for k, r in enumerate(rows)]


def _cell(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def markdown(rows: Sequence[Mapping[str, Any]], fields: Sequence[str], tasks: Sequence[str]) -> str:
    """The ranked table: searched values, objective, worst case, per-task grid and nominal."""
    head = ["rank", "config", *fields, "objective", "worst score"]
    for t in tasks:
        head += [f"{t} grid mean ± seed sd", f"{t} worst", f"{t} nominal"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        name = f"{r['config']} (base)" if r["is_base"] else str(r["config"])
        cells = [str(r["rank"]), name, *(_cell(r[f]) for f in fields)]
        cells += [f"{r['objective']:.3f}", f"{r['worst_score']:.3f}"]
        for t in tasks:
            cells += [
                f"{r[f'{t}/grid_mean']:.1f} ± {r[f'{t}/grid_mean_seed_std']:.1f}",
                f"{r[f'{t}/worst_case']:.1f}",
                f"{r[f'{t}/nominal']:.1f}",
            ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def train_args(config: Any, algo: str) -> list[str]:
    """``train.py`` flags that rebuild ``config``, ``algo``'s: ``--algo`` and every field
    that differs from ``algo``'s default config (the fields its name sets aside)."""
    default = algorithms.configure(algo, {})
    fixed = {"algo", *algorithms.family_of(algo).fixed}
    args = ["--algo", algo]
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if f.name in fixed or value == getattr(default, f.name):
            continue
        flag = "--" + f.name.replace("_", "-")
        if isinstance(value, bool):
            args.append(flag if value else "--no-" + flag[2:])
        elif isinstance(value, tuple):
            args += [flag, *map(str, value)]
        else:
            args += [flag, "none" if value is None else str(value)]  # str(float): exact
    return args
