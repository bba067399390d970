"""The whole reproduction of Mankowitz et al. (AAAI 2018) from scratch, in one command.

    python reproduce.py                         # every agent, 5 seeds, sweeps, figures, tables
    python reproduce.py --resume                # continue an interrupted reproduction
    python reproduce.py --quick --out /tmp/r    # smoke test: tiny budgets, 2 seeds, 3 episodes
    python reproduce.py --quick --algos asap dqn

Stages, each printed with its wall time: ``train.py`` for every agent (linear:
misspecified, ASAP, robust ASAP, batch ROPI on CartPole; deep: DQN, Option-DQN, RO-DQN,
domain randomisation, soft-robust on CartPole and Acrobot in one network, and the main job,
``dr-worst``, on ``train.py``'s defaults), then
``eval_sweep.py`` over the linear runs and over the deep runs (the paper's grids, 100
episodes per setting), then the learned option partitions of ASAP and robust ASAP
(Figure 1b), then ``REPORT.md``, the tables the report quotes. Layout of ``--out``:

    reproduce.json          the plan (agents, seeds, flags); --resume refuses a different one
    runs/<algo>/            train.py's run directories
    sweeps/linear, deep/    eval_sweep.py's outputs (sweep.csv, summary.md, figures)
    figures/partition.png   the option partitions
    timings.json            wall time of every stage that ran
    REPORT.md               nominal returns, sweep summaries, return per setting, timings

An existing ``--out`` is never replaced unless ``--overwrite``. ``--resume`` skips finished
stages (a run with its ``evaluation.json``, a sweep with its ``summary.md``, an existing
figure) and continues an interrupted run with ``train.py --resume``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

ROOT = os.path.dirname(os.path.abspath(__file__))
LINEAR = ("misspecified", "asap", "robust-asap", "ropi")
DEEP = ("dqn", "odqn", "rodqn", "dr", "soft-robust", "dr-worst")
MAIN = "dr-worst"  # the main job: trained as ``python train.py`` trains it, on its defaults
PARTITION_AGENTS = ("asap", "robust-asap")

# Budgets. Linear and the main job: train.py's defaults. The paper's deep agents: 150k env
# steps per task, not the paper's 3000 episodes (which do not fit the 2-core machine; see
# REPRODUCTION.md), one environment per task and an update every env step (half the
# updates halve the time but not the returns: BENCHMARKS.md, "Update interval").
FULL = {
    "seeds": 5,
    "episodes": 100,
    "linear": [],
    "ropi": [],
    "deep": ["--total-episodes", "none", "--max-steps", "150000", "--chunk-steps", "15000"],
    "main": [],
}  # fmt: skip
QUICK = {
    "seeds": 2,
    "episodes": 3,
    "linear": ["--max-steps", "1000", "--chunk-steps", "1000"],
    "ropi": ["--max-steps", "800", "--chunk-steps", "800", "--rollout-steps", "50"],
    "deep": ["--total-episodes", "none", "--max-steps", "400", "--chunk-steps", "200",
             "--learning-starts", "100", "--buffer-size", "400"],
}  # fmt: skip
QUICK["main"] = QUICK["deep"]


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", default="reproduction", help="output directory")
    parser.add_argument("--quick", action="store_true", help="tiny budgets: a smoke test")
    parser.add_argument(
        "--algos", nargs="+", default=None, help=f"a subset of {[*LINEAR, *DEEP]} (default: all)"
    )
    parser.add_argument("--seeds", type=int, default=None, help="seeds per agent (default 5)")
    parser.add_argument(
        "--deep-flags",
        default=None,
        help="train.py budget flags of the paper's deep agents, not the main job "
        f"(default: {shlex.join(FULL['deep'])!r})",
    )
    parser.add_argument("--resume", action="store_true", help="continue the reproduction in --out")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    args = parser.parse_args(argv)
    unknown = [a for a in args.algos or [] if a not in (*LINEAR, *DEEP)]
    if unknown:
        parser.error(f"unknown --algos {unknown}; choose from {[*LINEAR, *DEEP]}")
    if args.seeds is not None and args.seeds < 1:
        parser.error(f"--seeds must be >= 1, got {args.seeds}")
    if args.resume and args.overwrite:
        parser.error("--resume and --overwrite exclude each other")
    return args


def make_plan(args: argparse.Namespace) -> dict[str, Any]:
    """Everything that decides the results; saved so that a resume continues the same thing."""
    budget = QUICK if args.quick else FULL
    algos = [a for a in (*LINEAR, *DEEP) if args.algos is None or a in args.algos]
    seeds = args.seeds or budget["seeds"]
    train = {}
    deep = shlex.split(args.deep_flags) if args.deep_flags is not None else budget["deep"]
    for algo in algos:
        if algo == MAIN:
            flags = budget["main"]
        else:
            flags = deep if algo in DEEP else budget["ropi" if algo == "ropi" else "linear"]
        train[algo] = ["--algo", algo, "--seeds", str(seeds), *flags,
                       "--eval-episodes", str(budget["episodes"])]  # fmt: skip
    return {"quick": args.quick, "algos": algos, "train": train, "episodes": budget["episodes"]}


def prepare_out(out: str, plan: dict[str, Any], *, resume: bool, overwrite: bool) -> None:
    """Creates ``out``, or checks that a resume continues the same plan; never replaces silently."""
    plan_path = os.path.join(out, "reproduce.json")
    if os.path.exists(out) and os.listdir(out):
        if overwrite:
            shutil.rmtree(out)
        elif not resume:
            raise FileExistsError(f"{out} exists; pass --resume to continue it or --overwrite")
        elif not os.path.exists(plan_path):
            raise FileNotFoundError(f"cannot resume {out}: {plan_path} does not exist")
        else:
            with open(plan_path) as f:
                saved = json.load(f)
            if saved != plan:
                raise ValueError(f"cannot resume {out}: its plan {saved} differs from {plan}")
            return
    os.makedirs(out, exist_ok=True)
    with open(plan_path, "w") as f:
        json.dump(plan, f, indent=1)


def call(script: str, argv: list[str]) -> None:
    """Runs ``python SCRIPT ARGV`` of this repository; its output streams through."""
    command = [sys.executable, os.path.join(ROOT, script), *argv]
    print("$ " + shlex.join(command), flush=True)
    code = subprocess.run(command, check=False).returncode
    if code:
        raise RuntimeError(f"{script} exited with status {code}: {shlex.join(command)}")


def train_stage(out: str, algo: str, flags: list[str]) -> Callable[[], None] | None:
    """``train.py`` for one agent, resumed if interrupted; ``None`` when already finished."""
    run_dir = os.path.join(out, "runs", algo)
    if os.path.exists(os.path.join(run_dir, "evaluation.json")):
        return None
    if os.path.exists(os.path.join(run_dir, "config.json")):
        mode = ["--resume"]
    else:
        mode = ["--overwrite"] if os.path.exists(run_dir) else []
    return lambda: call("train.py", [*flags, "--out", run_dir, *mode])


def sweep_stage(out: str, name: str, algos: list[str], episodes: int) -> Callable[[], None] | None:
    """``eval_sweep.py`` over the runs of ``algos`` (paper grids); ``None`` when already done."""
    sweep_dir = os.path.join(out, "sweeps", name)
    if not algos or os.path.exists(os.path.join(sweep_dir, "summary.md")):
        return None
    runs = [os.path.join(out, "runs", a) for a in algos]
    return lambda: call(
        "eval_sweep.py", [*runs, "--episodes", str(episodes), "--out", sweep_dir, "--overwrite"]
    )


def partition_stage(out: str, algos: list[str]) -> Callable[[], None] | None:
    """Figure 1b: seed 0's option partition of each ASAP agent trained; ``None`` when done."""
    agents = [a for a in PARTITION_AGENTS if a in algos]
    path = os.path.join(out, "figures", "partition.png")
    if not agents or os.path.exists(path):
        return None

    def run() -> None:
        import jax

        from robust_options import algorithms
        from robust_options.linear.figures import partition_plot

        policies = []
        for agent in agents:
            _, state, _ = algorithms.restore(os.path.join(out, "runs", agent))
            policies.append(jax.tree.map(lambda x: x[0], state.policy))
        os.makedirs(os.path.dirname(path), exist_ok=True)
        partition_plot(policies, [f"{a}, seed 0" for a in agents], path)
        print(f"partition plot: {path}")

    return run


Stages = list[tuple[str, Callable[[], None] | None]]


def train_stages(out: str, plan: dict[str, Any]) -> Stages:
    """``(name, run)`` per agent, ``run`` being ``None`` for a finished stage."""
    return [(f"train {a}", train_stage(out, a, plan["train"][a])) for a in plan["algos"]]


def analysis_stages(out: str, plan: dict[str, Any]) -> Stages:
    """The sweeps and the figure: built once training is done, since they read the runs."""
    algos, listed = plan["algos"], []
    for name, family in (("linear", LINEAR), ("deep", DEEP)):
        chosen = [a for a in algos if a in family]
        listed.append((f"sweep {name}", sweep_stage(out, name, chosen, plan["episodes"])))
    listed.append(("partition figure", partition_stage(out, algos)))
    return listed


def read_csv(path: str) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def nominal_table(out: str, algos: list[str]) -> list[str]:
    """Greedy return on each task's nominal model: mean ± std over seeds, and every seed."""
    lines = ["| agent | task | mean ± std over seeds | per seed |", "|---|---|---|---|"]
    for algo in algos:
        with open(os.path.join(out, "runs", algo, "evaluation.json")) as f:
            evaluation = json.load(f)
        for task, r in evaluation.items():
            per_seed = ", ".join(f"{x:.0f}" for x in r["mean_return_per_seed"])
            lines.append(f"| {algo} | {task} | {r['mean']:.1f} ± {r['std_over_seeds']:.1f} | "
                         f"{per_seed} |")  # fmt: skip
    return lines


def per_setting_tables(sweep_csv: str) -> list[str]:
    """Per task: mean return per setting (rows: agents), mean ± std over seeds."""
    rows = read_csv(sweep_csv)
    fixed = {"agent", "algo", "seed", "task", "mean_return", "std_return", "min_return",
             "max_return", "episodes"}  # fmt: skip
    lines = []
    for task in dict.fromkeys(r["task"] for r in rows):
        mine = [r for r in rows if r["task"] == task]
        field = next(k for k in mine[0] if k not in fixed and mine[0][k] != "")
        values = sorted({float(r[field]) for r in mine})
        lines += [f"\n{task}, mean return per {field} (mean ± std over seeds):\n",
                  "| agent | " + " | ".join(f"{v:g}" for v in values) + " |",
                  "|---|" + "---:|" * len(values)]  # fmt: skip
        for agent in dict.fromkeys(r["agent"] for r in mine):
            cells = []
            for v in values:
                seeds = [float(r["mean_return"]) for r in mine
                         if r["agent"] == agent and float(r[field]) == v]  # fmt: skip
                mean = sum(seeds) / len(seeds)
                std = (sum((s - mean) ** 2 for s in seeds) / len(seeds)) ** 0.5
                cells.append(f"{mean:.0f} ± {std:.0f}")
            lines.append(f"| {agent} | " + " | ".join(cells) + " |")
    return lines


def write_report(out: str, plan: dict[str, Any], timings: dict[str, float]) -> str:
    """``REPORT.md``: the tables REPRODUCTION.md quotes, from the files of this reproduction."""
    lines = ["# Reproduction report", "",
             f"Agents: {', '.join(plan['algos'])}; quick: {plan['quick']}.", "",
             "## Greedy return on the nominal models (train.py's evaluation)", "",
             *nominal_table(out, plan["algos"])]  # fmt: skip
    for name in ("linear", "deep"):
        sweep_dir = os.path.join(out, "sweeps", name)
        if not os.path.exists(os.path.join(sweep_dir, "summary.md")):
            continue
        with open(os.path.join(sweep_dir, "summary.md")) as f:
            summary = f.read().strip()
        lines += ["", f"## Sweep, {name} agents ({plan['episodes']} episodes per setting)", "",
                  summary, *per_setting_tables(os.path.join(sweep_dir, "sweep.csv"))]  # fmt: skip
    lines += ["", "## Wall time of each stage (seconds; the last time it ran)", "",
              "| stage | s |", "|---|---:|",
              *(f"| {k} | {v:.0f} |" for k, v in timings.items())]  # fmt: skip
    path = os.path.join(out, "REPORT.md")
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    return path


def run_stages(out: str, plan: dict[str, Any]) -> dict[str, str]:
    """Runs the unfinished stages in order, recording their times; returns each stage's status."""
    timings_path = os.path.join(out, "timings.json")
    timings: dict[str, float] = {}
    if os.path.exists(timings_path):
        with open(timings_path) as f:
            timings = json.load(f)
    status = {}
    for make_stages in (train_stages, analysis_stages):
        for name, run in make_stages(out, plan):
            if run is None:
                print(f"== {name}: finished before, skipped", flush=True)
                status[name] = "skipped"
                continue
            print(f"== {name}", flush=True)
            tic = time.perf_counter()
            run()
            timings[name] = time.perf_counter() - tic
            status[name] = f"{timings[name]:.0f} s"
            print(f"== {name}: {status[name]}", flush=True)
            with open(timings_path, "w") as f:
                json.dump(timings, f, indent=1)
    write_report(out, plan, timings)
    return status


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    plan = make_plan(args)
    try:
        prepare_out(args.out, plan, resume=args.resume, overwrite=args.overwrite)
    except (FileExistsError, FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    tic = time.perf_counter()
    try:
        status = run_stages(args.out, plan)
    except RuntimeError as err:
        print(f"error: {err}; continue with --resume", file=sys.stderr)
        return 1
    print("\nsummary:")
    for name, state in status.items():
        print(f"  {name:<20} {state}")
    print(f"total wall time {time.perf_counter() - tic:.0f} s; report in "
          f"{os.path.join(os.path.abspath(args.out), 'REPORT.md')}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
