"""The saved runs that a sweep or an audit reads (``eval_sweep.py``): restored under agent
names, and a reference run checked to have learned the tasks that they are measured on.

A run is restored as :func:`robust_options.algorithms.restore` gives it: ``(algorithm,
state of every seed, record)``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

from robust_options import algorithms
from robust_options.algorithm import Algorithm
from robust_options.config import import_plugin

Restored = tuple[Algorithm, Any, dict[str, Any]]  # algorithms.restore's (algorithm, state, record)


def agent_names(runs: Sequence[str]) -> list[str]:
    """The run directories' base names, or their paths where base names collide."""
    names = [os.path.basename(os.path.normpath(r)) for r in runs]
    pairs = zip(names, runs, strict=True)
    return [n if names.count(n) == 1 else os.path.normpath(r) for n, r in pairs]


def restore_runs(runs: Sequence[str], plugins: Sequence[str] = ()) -> dict[str, Restored]:
    """``agent name -> algorithms.restore(run)`` for every run, after importing ``plugins``
    (modules or ``.py`` files). Restoring a run imports its plugins, which register the
    custom tasks that a grid or box may name."""
    for plugin in plugins:
        import_plugin(plugin)
    names = agent_names(runs)
    return {n: algorithms.restore(r) for n, r in zip(names, runs, strict=True)}


def restore_reference_run(
    run: str | None, restored: dict[str, Restored], grids: Sequence[tuple[str, Any]] | None
) -> Restored | None:
    """``algorithms.restore(run)`` (``None`` without a run), checked to have learned every
    task of ``restored`` that will be swept or audited (``grids``: ``(task, grid or box)``
    pairs, ``None``: every task the runs learned); a ``ValueError`` names the ``run`` as
    ``--reference-run`` and the tasks it lacks."""
    if run is None:
        return None
    reference = algorithms.restore(run)
    learned = reference[0].tasks
    for algorithm, _, _ in restored.values():
        swept = [t for t in algorithm.tasks if grids is None or t in dict(grids)]
        missing = [t for t in swept if t not in learned]
        if missing:
            raise ValueError(f"--reference-run {run} learned {list(learned)}, not {missing}")
    return reference
