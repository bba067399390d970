"""Wall time and peak memory of each deep algorithm at the paper's budget, 5 seeds.

The paper trains for at most 3000 episodes in total (1500 per task here, the tasks step
in lockstep). Each algorithm runs as ``python train.py --algo A --seeds 5
--total-episodes 3000 --max-steps CAP`` in a child process; this prints its wall time
(compilation included), its peak resident memory (``wait4``'s ``ru_maxrss``), how many
seeds the step cap stopped short of their episodes ("capped"), the env steps and
episodes per task reached (mean over seeds; a run stops once every seed has spent its
episodes, or at the cap) and the mean greedy nominal return over seeds
(train.py's evaluation.json, 100 episodes per seed); it writes the table to
``OUT/paper_budget.json``.

A seed that never reaches Acrobot's goal plays 500-step episodes, so its 1500 episodes
take 750k steps; ``--max-steps 750000`` guarantees that the episode budget, never the
cap, ends the run. A smaller cap bounds the time of the algorithms that do not learn
Acrobot (the table says which runs the cap stopped).

    python benchmarks/paper_budget.py --out results/paper_budget            # cap 750k
    python benchmarks/paper_budget.py --max-steps 300000 --algos dqn odqn
    python benchmarks/paper_budget.py --smoke   # one tiny rodqn run in a temporary directory
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time

ALGOS = ("dqn", "odqn", "dr", "rodqn", "soft-robust")
TASKS = ("CartPole", "Acrobot")
EPISODES_PER_TASK = 3000 // len(TASKS)
CHUNK_STEPS = 15_000  # train.py's default chunk: the cap must be a multiple of it
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# --smoke: train.py flags of a run of seconds (its chunk replaces CHUNK_STEPS; the run of
# experiments/deep_runs.py's SMOKE_FLAGS).
SMOKE_FLAGS = ["--chunk-steps=100", "--learning-starts=50", "--buffer-size=200",
               "--batch-size=8", "--hidden-size=16", "--num-models=2",
               "--eval-episodes=2"]  # fmt: skip


def run_train(
    algo: str, out: str, seeds: int, max_steps: int, extra: tuple[str, ...] = ()
) -> tuple[float, float]:
    """Train ``algo`` into ``out``; ``(wall seconds, peak RSS in MB)`` of the child."""
    command = [
        sys.executable,
        os.path.join(ROOT, "train.py"),
        f"--algo={algo}",
        f"--seeds={seeds}",
        "--total-episodes=3000",
        f"--max-steps={max_steps}",
        f"--out={out}",
        *extra,
    ]
    start = time.perf_counter()
    child = subprocess.Popen(command, stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(child.pid, 0)
    wall = time.perf_counter() - start
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"error: {' '.join(command)} failed (status {status})")
    return wall, usage.ru_maxrss / 1024


def reached(out: str) -> dict[str, float]:
    """Mean over seeds of the last chunk's env steps and episodes per task, and how many
    seeds the cap stopped (a task short of its episodes)."""
    with open(os.path.join(out, "metrics.csv")) as f:
        rows = list(csv.DictReader(f))
    last = max(int(r["chunk"]) for r in rows)
    final = [r for r in rows if int(r["chunk"]) == last]
    short = [any(float(r[f"episodes/{t}"]) < EPISODES_PER_TASK for t in TASKS) for r in final]
    means = {"chunks": float(last), "capped_seeds": float(sum(short))}
    for task in TASKS:
        for kind in ("env_steps", "episodes"):
            values = [float(r[f"{kind}/{task}"]) for r in final]
            means[f"{kind}/{task}"] = sum(values) / len(values)
    return means


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--max-steps", type=int, default=750_000, help="cap, steps per task")
    parser.add_argument("--out", default="results/paper_budget", help="parent of the run dirs")
    parser.add_argument("--smoke", action="store_true", help="one tiny run: check that it runs")
    args = parser.parse_args()
    if args.smoke:
        args.algos, args.seeds, args.max_steps = ["rodqn"], 2, 200
        with tempfile.TemporaryDirectory() as tmp:
            args.out = os.path.join(tmp, "paper_budget")
            report(args, tuple(SMOKE_FLAGS))
        return
    if args.max_steps <= 0 or args.max_steps % CHUNK_STEPS:
        raise SystemExit(
            f"error: --max-steps {args.max_steps} is not a positive multiple of "
            f"{CHUNK_STEPS} (train.py's chunk)"
        )
    summary = os.path.join(args.out, "paper_budget.json")
    for path in [summary] + [os.path.join(args.out, a) for a in args.algos]:
        if os.path.exists(path):  # refuse before spending any time
            raise SystemExit(f"error: {path} exists; choose another --out")
    report(args)


def report(args: argparse.Namespace, extra: tuple[str, ...] = ()) -> None:
    """Trains every algorithm of ``args`` in turn, printing and saving its row."""
    summary = os.path.join(args.out, "paper_budget.json")
    rows = {}
    print(
        f"{'algo':12s} {'wall s':>8s} {'peak MB':>8s} {'capped':>6s} "
        + " ".join(f"{t + ' steps':>15s} {t + ' eps':>13s} {t + ' return':>16s}" for t in TASKS)
    )
    for algo in args.algos:
        out = os.path.join(args.out, algo)
        wall, peak = run_train(algo, out, args.seeds, args.max_steps, extra)
        with open(os.path.join(out, "evaluation.json")) as f:
            evaluation = json.load(f)
        row = {"wall_s": wall, "peak_mb": peak, **reached(out), "evaluation": evaluation}
        rows[algo] = row
        capped = f"{row['capped_seeds']:.0f}/{args.seeds}"
        cells = " ".join(
            f"{row[f'env_steps/{t}']:15.0f} {row[f'episodes/{t}']:13.0f} "
            f"{evaluation[t]['mean']:16.1f}"
            for t in TASKS
        )
        print(f"{algo:12s} {wall:8.0f} {peak:8.0f} {capped:>6s} {cells}", flush=True)
        with open(summary, "w") as f:  # after each algorithm, so a stopped run keeps its rows
            record = {"max_steps": args.max_steps, "seeds": args.seeds, "runs": rows}
            json.dump(record, f, indent=1)


if __name__ == "__main__":
    main()
