"""Figures: learning curves of a run (mean and range over seeds)."""

from __future__ import annotations

import csv
import os
from collections import defaultdict

import matplotlib

matplotlib.use("Agg")  # files only; never needs a display
import matplotlib.pyplot as plt
import numpy as np


def learning_curves(metrics_csv: str | os.PathLike, out_png: str | os.PathLike) -> None:
    """One panel per metric against env steps (or chunks): mean line, min-max band over seeds."""
    with open(metrics_csv, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{metrics_csv} has no rows to plot")
    x_name = "env_steps" if "env_steps" in rows[0] else "chunk"
    names = [k for k in rows[0] if k not in ("chunk", "seed", x_name)]
    by_chunk: dict[int, list[dict[str, str]]] = defaultdict(list)
    for row in rows:
        by_chunk[int(row["chunk"])].append(row)
    chunks = sorted(by_chunk)
    x = [np.mean([float(r[x_name]) for r in by_chunk[c]]) for c in chunks]
    fig, axes = plt.subplots(1, len(names), figsize=(4 * len(names), 3.2), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        values = np.array([[float(r[name]) for r in by_chunk[c]] for c in chunks])
        ax.plot(x, values.mean(1), lw=1.5)
        ax.fill_between(x, values.min(1), values.max(1), alpha=0.25)
        ax.set_title(name, fontsize=9)
        ax.set_xlabel(x_name.replace("_", " "))
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)


def sweep_curves(
    curves: dict[str, tuple[np.ndarray, np.ndarray]],
    field: str,
    task: str,
    out_png: str | os.PathLike,
    solved: float | None = None,
    reference: tuple[np.ndarray, np.ndarray, str] | None = None,
) -> None:
    """Return against one parameter, one line per agent (mean over seeds, min-max band).

    ``curves`` maps an agent to ``(values, per_seed_returns)`` with ``per_seed_returns``
    of shape ``(seeds, len(values))`` (the paper's Figures 2a and 2b). ``reference``,
    ``(values, returns, label)``, is drawn as a grey dashed line (e.g. the oracle).
    """
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for agent, (values, per_seed) in curves.items():
        order = np.argsort(values)
        x, y = values[order], per_seed[:, order]
        ax.plot(x, y.mean(0), marker="o", ms=3, label=agent)
        ax.fill_between(x, y.min(0), y.max(0), alpha=0.2)
    if reference is not None:
        x, y, label = reference
        order = np.argsort(x)
        ax.plot(np.asarray(x)[order], np.asarray(y)[order], color="0.4", ls="--", marker="x",
                ms=4, lw=1, label=label)  # fmt: skip
    if solved is not None:
        ax.axhline(solved, color="k", lw=0.8, ls="--", label="solved")
    ax.set_xlabel(field)
    ax.set_ylabel("mean return")
    ax.set_title(task)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_png, dpi=120)
    plt.close(fig)


def sweep_heatmap(
    x: np.ndarray,
    y: np.ndarray,
    values: np.ndarray,
    labels: tuple[str, str],
    title: str,
    out_png: str | os.PathLike,
) -> None:
    """Mean return over a 2-D grid: ``values[i, j]`` at ``(x[i], y[j])``."""
    fig, ax = plt.subplots(figsize=(5.2, 4.2))
    mesh = ax.pcolormesh(y, x, values, shading="nearest")
    fig.colorbar(mesh, ax=ax, label="mean return")
    ax.set_xlabel(labels[1])
    ax.set_ylabel(labels[0])
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(out_png, dpi=120)
    plt.close(fig)
