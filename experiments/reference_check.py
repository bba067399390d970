"""A reference run scored against per-model oracles: its fraction of the oracle's return.

At each setting of an oracle table (``experiments/oracle.py``: a paper grid, or a box's
centre, corners and further points), every seed of the reference run (e.g. the
``universal`` agent, told the model it acts in) is scored on the oracle's episodes
(``jax.random.key(0)``, the table's episode count), and its fraction of the oracle is

    fraction = (R_ref - R_floor) / (R_oracle - R_floor),

``R_floor`` the task's lowest return (0 for CartPole, -500 for Acrobot). A reference
whose fraction is near 1 everywhere it was checked can stand in for a per-model oracle
anywhere in the box (regret in ``eval_sweep.py --reference-run``).

    python experiments/reference_check.py runs/universal docs/oracle.json oracle-box.json \\
        --out reference-check.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile

import jax
import numpy as np

from robust_options import algorithms, envs
from robust_options.envs.sets import from_values
from robust_options.evaluate import evaluate_grid


def settings_of(task: str, entry: dict) -> tuple[list[str], np.ndarray]:
    """A table entry's fields and its settings' values ``(settings, fields)``."""
    if "points" in entry:
        return list(entry["fields"]), np.asarray(entry["points"], np.float64)
    return [entry["field"]], np.asarray(entry["values"], np.float64)[:, None]


def check(algorithm, state, tasks: tuple, table: dict) -> list[dict]:
    """One row per (task, setting) of ``table`` the run learnt: the oracle's mean, each
    seed's return and fraction of it."""
    rows = []
    for task, entry in table["tasks"].items():
        if task not in tasks:
            continue
        index, env = tasks.index(task), envs.make(task)
        fields, values = settings_of(task, entry)
        grid = from_values(env.default_params, **dict(zip(fields, values.T, strict=True)))
        floor = envs.TASKS[task].return_range(int(env.default_params.max_steps_in_episode))[0]

        def score(seed_state, index=index, env=env, grid=grid):
            policy = algorithm.policy(seed_state, index)
            return evaluate_grid(env, policy, grid.params, jax.random.key(0), table["episodes"])[0]

        returns = np.asarray(jax.jit(jax.vmap(score))(state), np.float64).mean(axis=2)
        for i, point in enumerate(values):
            oracle, got = float(entry["mean"][i]), returns[:, i]
            fraction = (
                (got - floor) / (oracle - floor) if oracle > floor else np.full_like(got, 1.0)
            )
            rows.append({"task": task, **dict(zip(fields, point.tolist(), strict=True)),
                         "oracle": oracle, "reference": got.round(2).tolist(),
                         "fraction": fraction.round(4).tolist()})  # fmt: skip
    return rows


# --smoke: a tiny universal CartPole run over this box, checked at two of its points.
SMOKE_BOX = "CartPole:length=0.5~5,masspole=0.05~0.5"
SMOKE_FLAGS = ("--algo universal --tasks CartPole --max-steps 200 --chunk-steps 200 "
               "--buffer-size 128 --batch-size 8 --learning-starts 50 --hidden-size 16 "
               "--seeds 2 --eval-episodes 0")  # fmt: skip


def smoke_inputs(directory: str) -> list[str]:
    """The arguments of a check of a tiny run against a two-point table in ``directory``."""
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    import train  # the top-level script, beside experiments/

    run, table = os.path.join(directory, "run"), os.path.join(directory, "oracle.json")
    if train.main([*SMOKE_FLAGS.split(), "--uncertainty", SMOKE_BOX, "--out", run]) != 0:
        raise SystemExit("error: the smoke run did not train")
    points = {"fields": ["length", "masspole"], "points": [[2.75, 0.275], [5.0, 0.5]]}
    with open(table, "w") as f:
        json.dump({"episodes": 2, "tasks": {"CartPole": {**points, "mean": [50, 120]}}}, f)
    return [run, table]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", nargs="?", help="the reference run directory")
    parser.add_argument("tables", nargs="*", help="oracle tables (experiments/oracle.py)")
    parser.add_argument("--out", default=None, help="a JSON file of the rows (not overwritten)")
    parser.add_argument("--smoke", action="store_true", help="a tiny run and table, seconds")
    args = parser.parse_args(argv)
    if args.smoke:
        with tempfile.TemporaryDirectory() as directory:
            return main(smoke_inputs(directory))
    if args.run is None or not args.tables:
        parser.error("give a reference run and at least one oracle table (or --smoke)")
    if args.out and os.path.exists(args.out):
        raise SystemExit(f"error: {args.out} exists; remove it or give another --out")
    algorithm, state, _ = algorithms.restore(args.run)
    rows = []
    for path in args.tables:
        with open(path) as f:
            rows += [dict(row, table=path) for row in check(algorithm, state, algorithm.tasks,
                                                            json.load(f))]  # fmt: skip
    if not rows:
        raise SystemExit(f"error: no table holds a task that {args.run} learnt")
    print("| task | setting | oracle | reference per seed | fraction per seed |")
    print("|---|---|---:|---|---|")
    for row in rows:
        kept = {k: v for k, v in row.items() if k not in ("oracle", "reference", "fraction")}
        point = ", ".join(f"{k} {v:g}" for k, v in kept.items() if k not in ("task", "table"))
        shown = lambda xs: ", ".join(f"{x:.3g}" for x in xs)
        print(f"| {row['task']} | {point} | {row['oracle']:.1f} | {shown(row['reference'])} | "
              f"{shown(row['fraction'])} |")  # fmt: skip
    lowest = min(min(row["fraction"]) for row in rows)
    print(f"lowest fraction of the oracle over {len(rows)} settings and every seed: {lowest:.3f}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"run": args.run, "rows": rows, "lowest_fraction": lowest}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
