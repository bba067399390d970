"""Restoring a saved deep run for the experiment scripts."""

from __future__ import annotations

from typing import Any

from robust_options import algorithms, deep


def restore_deep(run_dir: str) -> tuple[deep.DQNConfig, Any, dict[str, Any]]:
    """``(config, state of every seed, record)`` of a train.py deep run; exits otherwise."""
    built, state, record = algorithms.restore(run_dir)
    if not isinstance(built.config, deep.DQNConfig):
        raise SystemExit(f"error: {run_dir} is not a deep run (algo {record['algo']!r})")
    return built.config, state, record
