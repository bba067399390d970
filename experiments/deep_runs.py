"""Restoring a saved deep run for the experiment scripts, and a tiny one for their --smoke."""

from __future__ import annotations

import os
import sys
from typing import Any

from robust_options import algorithms, qlearning

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# train.py flags of a run small enough to train in seconds (both tasks, 2 seeds; the
# paper's episode budget, never reached). eval_sweep.py's and paper_budget.py's --smoke
# train the same run, so that a shared compilation cache compiles it once.
SMOKE_FLAGS = ["--seeds=2", "--total-episodes=3000", "--max-steps=200", "--chunk-steps=100",
               "--learning-starts=50", "--buffer-size=200", "--batch-size=8",
               "--hidden-size=16", "--num-models=2", "--eval-episodes=2"]  # fmt: skip


def restore_deep(run_dir: str) -> tuple[qlearning.DQNConfig, Any, dict[str, Any]]:
    """``(config, state of every seed, record)`` of a train.py deep run; exits otherwise."""
    algorithm, state, record = algorithms.restore(run_dir)
    if not isinstance(algorithm.config, qlearning.DQNConfig):
        raise SystemExit(f"error: {run_dir} is not a deep run (algo {record['algo']!r})")
    return algorithm.config, state, record


def smoke_run(directory: str, algo: str = "rodqn") -> str:
    """Trains a tiny ``algo`` run (:data:`SMOKE_FLAGS`) into ``directory/algo`` with
    ``train.py``'s ``main``; returns the run directory."""
    if ROOT not in sys.path:
        sys.path.insert(0, ROOT)
    import train

    out = os.path.join(directory, algo)
    if train.main(["--algo", algo, *SMOKE_FLAGS, "--out", out]) != 0:
        raise SystemExit(f"error: the smoke run of {algo} did not train")
    return out
