"""The audit's outputs: a CSV row per seed, everything as JSON, a table, two figures.

:func:`write` puts them into a directory for ``eval_sweep.py --attack``: ``audit.csv``
(:func:`rows`), ``audit.json`` (:func:`to_json`), ``audit.md`` (:func:`summary`: per
task and agent, :func:`~robust_options.audit.table.found_table`), and per task
``audit_TASK.png`` (:func:`progress_figure`, the search's progress) and
``audit_TASK_models.png`` (:func:`models_figure`, where in the box the worst models lie).
An audit by regret (:attr:`~robust_options.audit.results.TaskAudit.reference`) reports its
search's scores as regrets (:func:`shown`), and names the reference run in every file.
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import json
import os
import textwrap
from collections.abc import Mapping
from typing import Any

import numpy as np

from robust_options import envs
from robust_options.audit.results import SeedAudit, TaskAudit
from robust_options.audit.table import caption, found_table, markdown, reference_name

SUMMARY_FILE = "audit.md"


def shown(audit: TaskAudit, scores: Any) -> Any:
    """An audit's search and validation scores as reported: mean returns, or in an audit
    by regret the regrets (the scores, seed minus reference, negated)."""
    return scores if audit.reference is None else -np.asarray(scores)


def _scored(audit: TaskAudit, stage: str, score: float) -> dict[str, float]:
    """A stage's column: ``STAGE_return``, or ``STAGE_regret`` in an audit by regret."""
    if audit.reference is None:
        return {f"{stage}_return": score}
    return {f"{stage}_regret": float(shown(audit, score))}


def _regrets(s: SeedAudit, grid: bool) -> dict[str, float]:
    """An audit by regret's fresh columns for the model found (or the grid's, ``grid``):
    the reference's fresh return, the regret and its interval; none without a reference."""
    if s.regret is None:
        return {}
    r = s.regret
    reference, regret, ci = (
        (r.grid_reference_fresh_return, r.grid_fresh_regret, r.grid_fresh_regret_ci)
        if grid
        else (r.reference_fresh_return, r.fresh_regret, r.fresh_regret_ci)
    )
    at = "grid_" if grid else ""
    return {
        f"{at}reference_fresh_return": reference,
        f"{at}fresh_regret": regret,
        f"{at}fresh_regret_ci_low": ci[0],
        f"{at}fresh_regret_ci_high": ci[1],
    }


def _reference(audit: TaskAudit) -> dict[str, Any]:
    """The reference run's columns (``reference_run``, ``_algo``, ``_seeds``); none
    without one."""
    if audit.reference is None:
        return {}
    return {f"reference_{k}": v for k, v in dataclasses.asdict(audit.reference).items()}


def rows(agent: str, algo: str, audit: TaskAudit) -> list[dict[str, Any]]:
    """One CSV row per seed: the worst model found and its returns beside the grid's (in
    an audit by regret, also the reference's fresh returns and the regrets)."""
    out = []
    for s in audit.seeds:
        out.append(
            {
                "agent": agent,
                "algo": algo,
                "task": audit.task,
                "seed": s.seed,
                **{f"worst_{f}": v for f, v in s.worst.items()},
                **_scored(audit, "search", s.search_return),
                **_scored(audit, "validation", s.validation_return),
                "fresh_return": s.fresh_return,
                "fresh_ci_low": s.fresh_ci[0],
                "fresh_ci_high": s.fresh_ci[1],
                **_regrets(s, grid=False),
                **{f"grid_worst_{f}": v for f, v in s.grid_worst.items()},
                **_scored(audit, "grid_search", s.grid_search_return),
                "grid_fresh_return": s.grid_fresh_return,
                "grid_fresh_ci_low": s.grid_fresh_ci[0],
                "grid_fresh_ci_high": s.grid_fresh_ci[1],
                **_regrets(s, grid=True),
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
                **_reference(audit),
            }
        )
    return out


def to_json(agent: str, algo: str, audit: TaskAudit) -> dict[str, Any]:
    """Everything of one audit, JSON-ready: the box, the settings, per seed its row and
    its search's progress (in an audit by regret, the largest regret so far, and the
    reference run)."""
    reference = (
        {} if audit.reference is None else {"reference": dataclasses.asdict(audit.reference)}
    )
    return {
        "agent": agent,
        "algo": algo,
        "task": audit.task,
        **reference,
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
            {**row, "progress": _progress(audit, s).tolist()}
            for row, s in zip(rows(agent, algo, audit), audit.seeds, strict=True)
        ],
    }


def _progress(audit: TaskAudit, s: SeedAudit) -> np.ndarray:
    """A seed's progress as reported: evaluations, and the best score so far :func:`shown`."""
    return np.column_stack([s.progress[:, 0], shown(audit, s.progress[:, 1])])


def _against(audit: TaskAudit) -> str:
    """``" against REF"`` in an audit by regret against the run ``REF``, else nothing."""
    return "" if audit.reference is None else f" against {audit.reference.run}"


def _measure(audit: TaskAudit) -> str:
    """What an audit's figures show: ``"mean return"``, or the regret against its reference."""
    return "mean return" if audit.reference is None else f"regret{_against(audit)}"


def _span(audit: TaskAudit, return_range: tuple[float, float], values: np.ndarray) -> tuple:
    """A figure's value axis: the task's return range widened to ``values``; in an audit by
    regret, 0 widened to the regrets (at least one return wide)."""
    if audit.reference is None:
        return min(return_range[0], values.min()), max(return_range[1], values.max())
    low, high = min(0.0, values.min()), max(0.0, values.max())
    return low, max(high, low + 1.0)


def progress_figure(audits: Mapping[str, TaskAudit], return_range: tuple[float, float]) -> Any:
    """Best-so-far worst return (on the search's episodes) against evaluations, one line
    per agent and seed, each seed's grid worst a dotted line of its colour; the y axis
    spans the task's return range, the solved threshold dashed. In an audit by regret,
    the largest regret so far, the axis spanning 0 and the regrets."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2), layout="constrained")
    audit = next(iter(audits.values()))
    task = audit.task
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    line = 0
    for agent, a in audits.items():
        for s in a.seeds:
            colour = colours[line % len(colours)]
            line += 1
            progress = _progress(a, s)
            ax.step(
                progress[:, 0],
                progress[:, 1],
                where="post",
                color=colour,
                label=f"{agent} seed {s.seed}",
            )
            ax.axhline(shown(a, s.grid_search_return), color=colour, linestyle=":", linewidth=1)
    data = np.concatenate([_progress(a, s)[:, 1] for a in audits.values() for s in a.seeds])
    ax.set_ylim(*_span(audit, return_range, data))
    if audit.reference is None:
        ax.axhline(
            envs.TASKS[task].solved, color="grey", linestyle="--", linewidth=1, label="solved"
        )
    ax.set_xlabel("models evaluated (per seed)")
    scored = f"{audit.search_episodes}"
    if audit.tie_mass is not None and audit.search_episodes > 1:
        scored = f"{(audit.search_episodes + 1) // 2}, where tied {scored}"
    worst = "worst mean return" if audit.reference is None else "largest regret"
    ax.set_ylabel(f"{worst} so far ({scored} episodes)")
    searched = "worst-model search" if audit.reference is None else "largest-regret search"
    grid = "worst" if audit.reference is None else "largest regret"
    ax.set_title(
        textwrap.fill(f"{task}: {searched} over {_ranges(audit)}{_against(audit)}", 80)
        + f"\ndotted: the {audit.grid_points}^{audit.box.dims} grid's {grid}",
        fontsize=9,
    )
    ax.legend(fontsize=7, ncol=2)
    return fig


def _ranges(audit: TaskAudit) -> str:
    """``"length 0.5-5, masspole 0.05-0.5"``: the box's fields and bounds."""
    return ", ".join(f"{f} {lo:g}-{hi:g}" for f, (lo, hi) in audit.box.bounds.items())


def _padded(bounds: tuple[float, float]) -> tuple[float, float]:
    """``bounds`` widened by 3% of their span at each end (a point on a face stays whole)."""
    low, high = bounds
    margin = 0.03 * (high - low)
    return low - margin, high + margin


def models_figure(audits: Mapping[str, TaskAudit], return_range: tuple[float, float]) -> Any:
    """Where in the box the worst models lie, for one task: a row per agent, a panel per
    pair of the box's fields, every model each seed's search scored a dot coloured by its
    mean return on the search's episodes (the colours span the task's return range, and
    the worst are drawn on top), each seed's model found a red star. A 1-D box: the
    field against that return. In an audit by regret, coloured by the regret."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from robust_options.plots import field_label

    first = next(iter(audits.values()))
    spec, fields, measure = envs.TASKS[first.task], first.box.fields, _measure(first)
    pairs = list(itertools.combinations(range(len(fields)), 2)) or [(0, None)]
    scored = np.concatenate(
        [shown(a, s.searched_returns) for a in audits.values() for s in a.seeds]
    )
    low, high = _span(first, return_range, scored)
    width = max(6.0, 3.3 * len(pairs) + 1.4)
    fig, axes = plt.subplots(
        len(audits),
        len(pairs),
        squeeze=False,
        layout="constrained",
        figsize=(width, 3.0 * len(audits) + 1.0),
    )
    for row, (agent, audit) in zip(axes, audits.items(), strict=True):
        points = np.concatenate([s.searched for s in audit.seeds])
        scores = np.concatenate([s.searched_returns for s in audit.seeds])
        order = np.argsort(-scores, kind="stable")  # the lowest scores, the worst, on top
        values = shown(audit, scores)[order]
        for ax, (i, j) in zip(row, pairs, strict=True):
            y = values if j is None else points[order, j]
            dots = ax.scatter(
                points[order, i], y, c=values, s=9, cmap="viridis", vmin=low, vmax=high
            )
            for s in audit.seeds:
                y = shown(audit, s.search_return) if j is None else s.worst[fields[j]]
                at = (s.worst[fields[i]], y)
                ax.scatter(
                    *at,
                    marker="*",
                    s=170,
                    color="red",
                    edgecolor="black",
                    linewidth=0.6,
                    zorder=3,
                    clip_on=False,
                )
                ax.annotate(
                    f"seed {s.seed}", at, fontsize=7, xytext=(4, 4), textcoords="offset points"
                )
            ax.set_xlim(*_padded(audit.box.bounds[fields[i]]))
            ax.set_xlabel(field_label(spec, fields[i]), fontsize=8)
            if j is None:
                ax.set_ylim(*_padded((low, high)))
                ax.set_ylabel(f"{measure} ({audit.search_episodes} search episodes)", fontsize=8)
            else:
                ax.set_ylim(*_padded(audit.box.bounds[fields[j]]))
                ax.set_ylabel(field_label(spec, fields[j]), fontsize=8)
            ax.set_title(agent, fontsize=8)
    bar = fig.colorbar(dots, ax=axes, label=f"{measure} on the search's episodes")
    bar.formatter.set_useOffset(False)
    worst = "the worst models" if first.reference is None else "the models of largest regret"
    text = (
        f"{first.task}: where {worst} lie in {_ranges(first)}. Dots: every model "
        f"each seed's search scored ({first.budget} per seed); red stars: each seed's model "
        "found"
    )
    fig.suptitle(textwrap.fill(text, int(14 * width)), fontsize=9)
    return fig


def _searched_by(a: TaskAudit) -> str:
    """``audit.md``'s sentence on an audit by regret: the reference run (named, with its
    algorithm) and what was searched for; nothing for an audit of returns."""
    if a.reference is None:
        return ""
    return (
        f" Searched by regret against the reference run {reference_name(a)}: per seed the "
        "model where the reference's mean return over its seeds minus the seed's, on common "
        "episodes, is largest."
    )


def summary(audits: Mapping[str, Mapping[str, TaskAudit]]) -> str:
    """``audit.md``: per task its figures, and per agent the box, the protocol and
    :func:`~robust_options.audit.table.found_table` as Markdown."""
    lines = [
        "# Audit: the worst model found in each box",
        "",
        "Per seed: the model the audit found (its coordinates), its mean return on fresh "
        "episodes that no step of the search saw and their 95% percentile-bootstrap "
        "interval, and the same for the worst model of the box's grid. audit.csv holds "
        "these and every setting, audit.json each search's progress too.",
    ]
    for task, by_agent in audits.items():
        lines += [
            "",
            f"## {task}",
            "",
            f"![where the searched models lie](audit_{task}_models.png)",
            "",
            f"![the search's progress](audit_{task}.png)",
        ]
        for agent, a in by_agent.items():
            protocol = (
                f"Box: {_ranges(a)}.{_searched_by(a)} Searched: {a.budget} models per seed on "
                f"{a.search_episodes} episodes each; the {a.shortlist} best and the grid's "
                f"worst re-scored on {a.validation_episodes} other episodes, the "
                f"{a.finalists} worst of those on {a.final_episodes} more. {caption(a)}."
            )
            lines += ["", f"### {agent}", "", protocol, "", markdown(found_table(a))]
    return "\n".join(lines) + "\n"


def write_progress_figure(
    path: str | os.PathLike, audits: Mapping[str, TaskAudit], return_range: tuple[float, float]
) -> None:
    """Saves :func:`progress_figure` at ``path`` and closes it (a sweep draws many)."""
    _save(progress_figure(audits, return_range), path)


def _save(fig: Any, path: str | os.PathLike) -> None:
    """Saves ``fig`` at ``path`` and closes it."""
    import matplotlib.pyplot as plt

    fig.savefig(path, dpi=120)
    plt.close(fig)


def write(
    out: str | os.PathLike,
    audits: Mapping[str, Mapping[str, TaskAudit]],
    algos: Mapping[str, str],
) -> None:
    """Writes ``audit.csv`` (a row per agent, task and seed), ``audit.json`` (the same with
    each box and search progress), ``audit.md`` (:func:`summary`) and per task
    ``audit_TASK.png`` and ``audit_TASK_models.png`` into ``out``.

    Args:
      out: an existing directory.
      audits: task -> agent -> its audit.
      algos: agent -> the run's algorithm.
    """
    table = [
        row
        for task in audits.values()
        for agent, a in task.items()
        for row in rows(agent, algos[agent], a)
    ]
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
    with open(os.path.join(out, SUMMARY_FILE), "w") as f:
        f.write(summary(audits))
    for task, by_agent in audits.items():
        steps = max(int(a.box.nominal.max_steps_in_episode) for a in by_agent.values())
        return_range = envs.TASKS[task].return_range(steps)
        write_progress_figure(os.path.join(out, f"audit_{task}.png"), by_agent, return_range)
        _save(models_figure(by_agent, return_range), os.path.join(out, f"audit_{task}_models.png"))
