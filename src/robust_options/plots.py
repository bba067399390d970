"""Figures: learning curves of a run, and robustness sweeps over one or two fields.

Every figure is built by a function that returns the :class:`~matplotlib.figure.Figure`
(``*_figure``; the tests read their limits and labels back) and written by a thin wrapper
that saves and closes it. Three rules keep the figures from misleading:

- colour and y limits are the task's return range (``TaskSpec.return_range``), never the
  data's own span: autoscaling a grid of returns in 199.99-200 paints a 199.98 cell as a
  failure;
- axes carry units, taken from the params' field documentation (``field [unit]: what``);
- the solved threshold is drawn, and every figure says what its line and band are.
"""

from __future__ import annotations

import csv
import math
import os
import re
import warnings
from collections.abc import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")  # files only; never needs a display
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import EngFormatter

from robust_options.algorithm import METRICS
from robust_options.envs import field_docs
from robust_options.envs.tasks import TaskSpec

# Columns of metrics.csv that index the rows, or that say only that a run has ended.
_BOOKKEEPING = ("chunk", "seed", "done")
# Failure counters: a panel only when they fire, then with a red title. Each maps to the
# value it holds while nothing has gone wrong.
FAILURE_SIGNALS = {"nonfinite_loss": 0.0, "first_nonfinite_step": -1.0, "rpvi_failures": 0.0}
_UNIT = re.compile(r"\s*\[([^\]]+)\]")


def _doc(spec: TaskSpec, field: str) -> str:
    """The ``param(doc=...)`` of a field of ``spec``'s params; an unknown field raises."""
    docs = field_docs(spec.params_type)
    if field not in docs:
        raise ValueError(f"{spec.params_type.__name__} has no field {field!r}")
    return docs[field]


def field_label(spec: TaskSpec, field: str) -> str:
    """``"field [unit]"`` for a field of ``spec``'s params (a table's column, a small axis):
    the task's uncertain field's is :attr:`TaskSpec.axis_label`; a field whose doc names
    no unit keeps its name."""
    unit = _UNIT.search(_doc(spec, field))
    if field == spec.field:
        return spec.axis_label
    return f"{field} [{unit.group(1)}]" if unit else field


def axis_label(spec: TaskSpec, field: str) -> str:
    """``"field [unit]: what it is"`` for a field of ``spec``'s params, for figure axes.

    The unit and description come from the field's ``param(doc=...)`` (e.g. CartPole's
    ``length`` -> ``"length [m]: half the pole's length"``); the name and unit are
    :func:`field_label`'s. A field whose doc names no unit keeps its name and description.
    """
    name = field_label(spec, field)
    what = _UNIT.sub("", _doc(spec, field), count=1).strip()
    words = what.split(" ", 1)
    if words[0].isupper():  # emphasis in the doc ("HALF the pole's length"), not an acronym
        what = " ".join([words[0].lower(), *words[1:]])
    return f"{name}: {what}" if what else name


def _limits(value_range: tuple[float, float], data: np.ndarray) -> tuple[float, float]:
    """``value_range``, widened to any finite data outside it (so that no value is clipped)."""
    low, high = map(float, value_range)
    if not low < high:
        raise ValueError(f"value_range must have low < high, got {value_range}")
    finite = data[np.isfinite(data)]
    if finite.size:
        low, high = min(low, float(finite.min())), max(high, float(finite.max()))
    return low, high


def _edges(centres: np.ndarray) -> np.ndarray:
    """Cell edges around sorted ``centres``: midpoints, the end cells mirrored (a lone
    value gets a cell 20% of its size wide, or 1 wide at zero)."""
    if len(centres) == 1:
        half = 0.1 * abs(centres[0]) or 0.5
        return np.array([centres[0] - half, centres[0] + half])
    mid = (centres[1:] + centres[:-1]) / 2
    return np.concatenate([[2 * centres[0] - mid[0]], mid, [2 * centres[-1] - mid[-1]]])


def _save(fig: Figure, out_png: str | os.PathLike, dpi: int) -> None:
    fig.savefig(out_png, dpi=dpi)
    plt.close(fig)


def _title(column: str) -> str:
    """A panel's title: the metric's meaning (:data:`~robust_options.algorithm.METRICS`), and
    its task where it is per task (``"episodes/CartPole"`` -> ``"episodes finished since
    the start, CartPole"``)."""
    name, _, label = column.partition("/")
    title = METRICS.get(name, name.replace("_", " "))
    return f"{title}, {label}" if label else title


def _x_axis(
    column: str, table: Mapping[str, np.ndarray], steps: Sequence[str], chunks: Sequence[int]
) -> tuple[np.ndarray, str]:
    """A panel's x values (mean over seeds) and label. A per-task metric's: its task's env
    steps; another's: the env steps per task (``--max-steps`` counts them so), their mean
    where the tasks' differ; ``env_steps`` where there is one; else the chunk."""
    own = f"env_steps/{column.partition('/')[2]}"
    if own in steps:
        return np.nanmean(table[own], axis=1), f"env steps of {own.partition('/')[2]}"
    if steps == ["env_steps"]:
        return np.nanmean(table["env_steps"], axis=1), "env steps (all environments)"
    if steps:
        per_task = np.stack([table[c] for c in steps])
        alike = bool(np.all(per_task == per_task[0]))
        label = "env steps per task" + ("" if alike else f" (mean over {len(steps)} tasks)")
        return np.nanmean(per_task.mean(axis=0), axis=1), label
    return np.array(chunks, float), "chunk"


def _quiet(column: str, values: np.ndarray) -> bool:
    """Holds its all-clear value (0, or a failure signal's own) in every row."""
    clear = FAILURE_SIGNALS.get(column.partition("/")[0], 0.0)
    return bool(np.all(values == clear))


def _band(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean, min and max over axis 1, ignoring NaN (a return before the first episode)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows stay NaN
        return np.nanmean(values, 1), np.nanmin(values, 1), np.nanmax(values, 1)


def learning_curves_figure(rows: Sequence[Mapping[str, str]], algo: str) -> Figure:
    """A grid of panels, one per metric of ``metrics.csv`` rows, against env steps.

    Each panel: the mean over seeds (line) and the min-max over seeds (band) per chunk,
    titled with what the metric counts. The x axis is env steps (:func:`_x_axis`: a
    per-task metric's own task's, else per task; the chunk where there are none). Metrics
    that are zero in every row, and failure signals that never fired, get no panel; a
    failure signal that fired gets one, titled in red.
    """
    if not rows:
        raise ValueError("metrics has no rows to plot")
    columns = list(rows[0])
    steps = [c for c in columns if c == "env_steps" or c.startswith("env_steps/")]
    chunks = sorted({int(r["chunk"]) for r in rows})
    seeds = sorted({int(r["seed"]) for r in rows})
    table = {c: np.full((len(chunks), len(seeds)), np.nan) for c in columns}
    at = {(c, s): (i, j) for i, c in enumerate(chunks) for j, s in enumerate(seeds)}
    for r in rows:
        i, j = at[int(r["chunk"]), int(r["seed"])]
        for c in columns:
            table[c][i, j] = float(r[c]) if r[c] != "" else np.nan
    names = [c for c in columns if c not in _BOOKKEEPING and c not in steps]
    shown = [c for c in names if not _quiet(c, table[c])]
    cols = min(3, max(1, len(shown)))
    nrows = max(1, math.ceil(len(shown) / cols))
    fig, axes = plt.subplots(
        nrows, cols, figsize=(4.2 * cols, 2.9 * nrows + 0.9), squeeze=False, layout="constrained"
    )
    for ax, name in zip(axes.flat, shown, strict=False):
        x, x_label = _x_axis(name, table, steps, chunks)
        mean, low, high = _band(table[name])
        ax.plot(x, mean, lw=1.5, label=f"mean over {len(seeds)} seeds")
        ax.fill_between(x, low, high, alpha=0.25, label="min-max over seeds")
        failure = name.partition("/")[0] in FAILURE_SIGNALS
        ax.set_title(_title(name), fontsize=9, color="tab:red" if failure else "black")
        ax.set_xlabel(x_label)
        ax.xaxis.set_major_formatter(EngFormatter(sep=""))  # 200k, not 200000 run together
        ax.grid(alpha=0.3)
    for ax in axes.flat[len(shown) :]:
        ax.set_axis_off()
    if shown:
        axes.flat[0].legend(fontsize=7)
    hidden = sorted({c.partition("/")[0] for c in names if c not in shown})
    note = f"; not drawn (zero or never fired in every row): {', '.join(hidden)}" if hidden else ""
    fig.suptitle(
        f"{algo}: learning curves, {len(seeds)} seeds\n"
        f"line: mean over seeds, band: min-max over seeds{note}",
        fontsize=10,
    )
    return fig


def learning_curves(metrics_csv: str | os.PathLike, out_png: str | os.PathLike, algo: str) -> None:
    """Writes :func:`learning_curves_figure` of a run's ``metrics.csv`` to ``out_png``."""
    with open(metrics_csv, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{metrics_csv} has no rows to plot")
    _save(learning_curves_figure(rows, algo), out_png, dpi=110)


def sweep_curves_figure(
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
    label: str,
    task: str,
    value_range: tuple[float, float],
    *,
    ylabel: str = "mean return",
    solved: float | None = None,
    reference: tuple[np.ndarray, np.ndarray, str] | None = None,
) -> Figure:
    """Return against one parameter, one line per agent (mean over seeds, min-max band).

    ``curves`` maps an agent to ``(values, per_seed_returns)`` with ``per_seed_returns``
    of shape ``(seeds, len(values))`` (the paper's Figures 2a and 2b); ``label`` is the x
    axis (:func:`axis_label`), ``ylabel`` the y axis (e.g. ``"mean return over 100
    episodes"``). The y limits are ``value_range`` (the task's return range).
    ``reference``, ``(values, returns, label)``, is drawn as a grey dashed line (e.g. the
    oracle).
    """
    fig, ax = plt.subplots(figsize=(5.8, 3.9), layout="constrained")
    data = [np.asarray(y, float).ravel() for _, y in curves.values()]
    for agent, (values, per_seed) in curves.items():
        order = np.argsort(values)
        x, y = np.asarray(values)[order], np.asarray(per_seed)[:, order]
        ax.plot(x, y.mean(0), marker="o", ms=3, label=agent)
        ax.fill_between(x, y.min(0), y.max(0), alpha=0.2)
    if reference is not None:
        x, y, ref_label = reference
        order = np.argsort(x)
        ax.plot(
            np.asarray(x)[order],
            np.asarray(y)[order],
            color="0.4",
            ls="--",
            marker="x",
            ms=4,
            lw=1,
            label=ref_label,
        )
        data.append(np.asarray(y, float).ravel())
    if solved is not None:
        ax.axhline(solved, color="k", lw=0.8, ls=":", label=f"solved ({solved:g})")
    low, high = _limits(value_range, np.concatenate(data) if data else np.empty(0))
    margin = 0.03 * (high - low)
    ax.set_ylim(low - margin, high + margin)
    ax.yaxis.get_major_formatter().set_useOffset(False)
    ax.set_xlabel(label)
    ax.set_ylabel(ylabel)
    ax.set_title(f"{task}: line = mean over seeds, band = min-max over seeds", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def sweep_curves(
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
    label: str,
    task: str,
    out_png: str | os.PathLike,
    value_range: tuple[float, float],
    *,
    ylabel: str = "mean return",
    solved: float | None = None,
    reference: tuple[np.ndarray, np.ndarray, str] | None = None,
) -> None:
    """Writes :func:`sweep_curves_figure` to ``out_png``."""
    fig = sweep_curves_figure(
        curves, label, task, value_range, ylabel=ylabel, solved=solved, reference=reference
    )
    _save(fig, out_png, dpi=120)


def sweep_heatmap_figure(
    x: np.ndarray,
    y: np.ndarray,
    values: np.ndarray,
    labels: tuple[str, str],
    title: str,
    value_range: tuple[float, float],
    *,
    solved: float | None = None,
    colorbar_label: str = "mean return",
) -> Figure:
    """Mean return over a 2-D grid: ``values[i, j]`` at ``(x[i], y[j])``, ``x`` vertical.

    The colour limits are ``value_range`` (the task's return range), so that one colour
    means one return whatever the grid holds; the colorbar has no offset notation. With
    ``solved``, the threshold is a line on the colorbar and every cell below it is marked
    with a cross; the title gives the cells' actual span.
    """
    x, y, values = np.asarray(x, float), np.asarray(y, float), np.asarray(values, float)
    if values.shape != (len(x), len(y)):
        raise ValueError(f"values has shape {values.shape}, expected {(len(x), len(y))}")
    low, high = _limits(value_range, values)
    rows, cols = np.argsort(x), np.argsort(y)
    x, y, values = x[rows], y[cols], values[np.ix_(rows, cols)]
    fig, ax = plt.subplots(figsize=(5.6, 4.6), layout="constrained")
    mesh = ax.pcolormesh(_edges(y), _edges(x), values, vmin=low, vmax=high, cmap="viridis")
    title += f"\ncells span {np.nanmin(values):.5g} to {np.nanmax(values):.5g}"
    if solved is not None:
        below = values < solved
        colorbar_label += f"\n(red line: solved, {solved:g})"
        title += (
            f"; x: below solved, {np.sum(below)} of {below.size}"
            if below.any()
            else f"; every cell solved (>= {solved:g})"
        )
        yy, xx = np.meshgrid(y, x)
        ax.scatter(yy[below], xx[below], marker="x", color="red", s=18, lw=1)
    bar = fig.colorbar(mesh, ax=ax, label=colorbar_label)
    bar.formatter.set_useOffset(False)
    if solved is not None:
        bar.ax.axhline(solved, color="red", lw=2)
    for axis, grid in ((ax.xaxis, y), (ax.yaxis, x)):
        if len(grid) <= 10:
            axis.set_ticks(grid)
        axis.get_major_formatter().set_useOffset(False)
    ax.set_xlabel(labels[1])
    ax.set_ylabel(labels[0])
    ax.set_title(title, fontsize=9)
    return fig


def sweep_heatmap(
    x: np.ndarray,
    y: np.ndarray,
    values: np.ndarray,
    labels: tuple[str, str],
    title: str,
    out_png: str | os.PathLike,
    value_range: tuple[float, float],
    *,
    solved: float | None = None,
    colorbar_label: str = "mean return",
) -> None:
    """Writes :func:`sweep_heatmap_figure` to ``out_png``."""
    fig = sweep_heatmap_figure(
        x, y, values, labels, title, value_range, solved=solved, colorbar_label=colorbar_label
    )
    _save(fig, out_png, dpi=120)
