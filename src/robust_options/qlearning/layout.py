"""Row layout of the deep runner state, and key and schedule helpers.

Per-task leaves have a leading task axis; per-environment leaves have a leading axis of
``num_tasks * num_envs`` rows, task-major (row ``k * num_envs + j`` is environment ``j``
of task ``k``), so one environment per task keeps the per-task layout.
"""

from __future__ import annotations

from typing import Any

import jax


def task_slice(tree: Any, task: int) -> Any:
    """Task ``task``'s slice of a pytree with a leading task axis."""
    return jax.tree.map(lambda x: x[task], tree)


def by_task(tree: Any, num_tasks: int) -> Any:
    """Leaves ``(num_tasks * n, ...)`` (task-major rows) as ``(num_tasks, n, ...)``."""
    return jax.tree.map(lambda x: x.reshape(num_tasks, -1, *x.shape[1:]), tree)


def rows(tree: Any) -> Any:
    """The inverse of :func:`by_task`: leaves ``(num_tasks, n, ...)`` as rows."""
    return jax.tree.map(lambda x: x.reshape(-1, *x.shape[2:]), tree)


def stack(trees: list[Any]) -> Any:
    """Pytrees of the same structure stacked on a new leading axis."""
    return jax.tree.map(lambda *xs: jax.numpy.stack(xs), *trees)


def split_keys(key: jax.Array, n: int) -> jax.Array:
    """``n`` keys from ``key``, ``(n,)``: ``key`` itself when ``n == 1``.

    So one environment (or one update per step) draws what it would draw alone.
    """
    return key[None] if n == 1 else jax.random.split(key, n)


def is_due(steps: jax.Array, before: jax.Array, every: int) -> jax.Array:
    """Whether a multiple of ``every`` lies in ``(before, steps]``: an event is due.

    With one env step per scan step it is ``steps % every == 0``.
    """
    return steps // every > before // every
