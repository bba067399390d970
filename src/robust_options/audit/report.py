"""The audit's outputs: a CSV row per seed, everything as JSON, a figure of the search.

:func:`write` puts all three into a directory for ``eval_sweep.py --attack``: ``audit.csv``
(:func:`rows`), ``audit.json`` (:func:`to_json`) and ``audit_TASK.png`` per task
(:func:`progress_figure`).
"""

from __future__ import annotations

import csv
import json
import os
import textwrap
from collections.abc import Mapping
from typing import Any

import numpy as np

from robust_options import envs
from robust_options.audit.protocol import TaskAudit


def rows(agent: str, algo: str, audit: TaskAudit) -> list[dict[str, Any]]:
    """One CSV row per seed: the worst model found and its returns beside the grid's."""
    out = []
    for s in audit.seeds:
        out.append(
            {
                "agent": agent,
                "algo": algo,
                "task": audit.task,
                "seed": s.seed,
                **{f"worst_{f}": v for f, v in s.worst.items()},
                "search_return": s.search_return,
                "validation_return": s.validation_return,
                "fresh_return": s.fresh_return,
                "fresh_ci_low": s.fresh_ci[0],
                "fresh_ci_high": s.fresh_ci[1],
                **{f"grid_worst_{f}": v for f, v in s.grid_worst.items()},
                "grid_search_return": s.grid_search_return,
                "grid_fresh_return": s.grid_fresh_return,
                "grid_fresh_ci_low": s.grid_fresh_ci[0],
                "grid_fresh_ci_high": s.grid_fresh_ci[1],
                "evaluations": s.evaluations,
                "grid_models": audit.grid_points**audit.box.dims,
                "search_episodes": audit.search_episodes,
                "shortlist": audit.shortlist,
                "validation_episodes": audit.validation_episodes,
                "finalists": audit.finalists,
                "final_episodes": audit.final_episodes,
                "tie_mass": audit.tie_mass,
                "fresh_episodes": audit.fresh_episodes,
                "lanes": audit.lanes,
                "devices": audit.devices,
            }
        )
    return out


def to_json(agent: str, algo: str, audit: TaskAudit) -> dict[str, Any]:
    """Everything of one audit, JSON-ready: the box, the settings, per seed its row and
    its search's progress."""
    return {
        "agent": agent,
        "algo": algo,
        "task": audit.task,
        "box": audit.box.to_dict(),
        "budget": audit.budget,
        "grid_points": audit.grid_points,
        "search_episodes": audit.search_episodes,
        "fresh_episodes": audit.fresh_episodes,
        "shortlist": audit.shortlist,
        "validation_episodes": audit.validation_episodes,
        "finalists": audit.finalists,
        "final_episodes": audit.final_episodes,
        "tie_mass": audit.tie_mass,
        "stages": {stage: c._asdict() for stage, c in audit.stages.items()},
        "lanes": audit.lanes,
        "devices": audit.devices,
        "seed": audit.key_seed,
        "wall_s": audit.wall_s,
        "seeds": [
            {**row, "progress": s.progress.tolist()}
            for row, s in zip(rows(agent, algo, audit), audit.seeds, strict=True)
        ],
    }


def progress_figure(audits: Mapping[str, TaskAudit], return_range: tuple[float, float]) -> Any:
    """Best-so-far worst return (on the search's episodes) against evaluations, one line
    per agent and seed, each seed's grid worst a dotted line of its colour; the y axis
    spans the task's return range, the solved threshold dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2), layout="constrained")
    task = next(iter(audits.values())).task
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    line = 0
    for agent, audit in audits.items():
        for s in audit.seeds:
            colour = colours[line % len(colours)]
            line += 1
            ax.step(s.progress[:, 0], s.progress[:, 1], where="post", color=colour,
                    label=f"{agent} seed {s.seed}")  # fmt: skip
            ax.axhline(s.grid_search_return, color=colour, linestyle=":", linewidth=1)
    low, high = return_range
    data = np.concatenate([s.progress[:, 1] for a in audits.values() for s in a.seeds])
    ax.set_ylim(min(low, data.min()), max(high, data.max()))
    ax.axhline(envs.TASKS[task].solved, color="grey", linestyle="--", linewidth=1,
               label="solved")  # fmt: skip
    audit = next(iter(audits.values()))
    ax.set_xlabel("models evaluated (per seed)")
    scored = f"{audit.search_episodes}"
    if audit.tie_mass is not None and audit.search_episodes > 1:
        scored = f"{(audit.search_episodes + 1) // 2}, where tied {scored}"
    ax.set_ylabel(f"worst mean return so far ({scored} episodes)")
    ranges = ", ".join(f"{f} {lo:g}-{hi:g}" for f, (lo, hi) in audit.box.bounds.items())
    ax.set_title(
        textwrap.fill(f"{task}: worst-model search over {ranges}", 80)
        + f"\ndotted: the {audit.grid_points}^{audit.box.dims} grid's worst",
        fontsize=9,
    )
    ax.legend(fontsize=7, ncol=2)
    return fig


def write_progress_figure(
    path: str | os.PathLike, audits: Mapping[str, TaskAudit], return_range: tuple[float, float]
) -> None:
    """Saves :func:`progress_figure` at ``path`` and closes it (a sweep draws many)."""
    import matplotlib.pyplot as plt

    fig = progress_figure(audits, return_range)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write(
    out: str | os.PathLike,
    audits: Mapping[str, Mapping[str, TaskAudit]],
    algos: Mapping[str, str],
) -> None:
    """Writes ``audit.csv`` (a row per agent, task and seed), ``audit.json`` (the same with
    each box and search progress) and ``audit_TASK.png`` per task into ``out``.

    Args:
      out: an existing directory.
      audits: task -> agent -> its audit.
      algos: agent -> the run's algorithm.
    """
    table = [
        row for task in audits.values() for agent, a in task.items()
        for row in rows(agent, algos[agent], a)
    ]  # fmt: skip
    fields = list(dict.fromkeys(k for row in table for k in row))
    with open(os.path.join(out, "audit.csv"), "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(table)
    with open(os.path.join(out, "audit.json"), "w") as f:
        everything = [
            to_json(agent, algos[agent], a) for task in audits.values() for agent, a in task.items()
        ]
        json.dump({"audits": everything}, f, indent=2)
    for task, by_agent in audits.items():
        steps = max(int(a.box.nominal.max_steps_in_episode) for a in by_agent.values())
        return_range = envs.TASKS[task].return_range(steps)
        write_progress_figure(os.path.join(out, f"audit_{task}.png"), by_agent, return_range)
