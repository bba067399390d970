"""The worst-model audit (``eval_sweep.py --attack``) against random and dense-grid search.

For one saved run (every seed) and, per task it learned, one 4-D box and the paper's 1-D
range, three measurements:

- **time**: ``robust_options.audit.audit_run`` with the default budget, end to end
  (compilation included, ``jax.clear_caches()`` first), then ``--repeats - 1`` more times
  warm; the first and the median of the rest are printed, for each of ``--devices`` (the
  devices its episodes are split over; default: all, one per core), and each count's
  times over the first count's;
- **random**: ``--random`` models drawn uniformly from the 4-D box (10^4 by default, more
  than ten times the audit's budget), each scored on ``--random-episodes`` episodes of the
  audit's search key (16 by default: 10^4 models x 32 episodes would take the
  shared 2-core machine 30 min per task); the worst per seed;
- **dense**: on the paper's 1-D range (or ``--line``'s), a 100-point grid scored on 32 of
  the search's episodes (``DENSE_EPISODES``, whatever the audit's count), its worst per
  seed; and the grid's minimum over the audit's fresh episodes themselves (selected on
  them: biased low).

Each reference's model and the audit's are then measured on the same
``--compare-episodes`` episodes (1,000 by default; a stream neither search saw): each
search's own score is biased low by its selection, and on flat stretches of a range
(Acrobot's heavy end) two models' 100-episode means differ by their noise, a rare failed
episode moving one by several returns. The audit passes a seed when its mean there is
at or below the upper end of the reference's 95% interval; the paired difference's
interval is printed beside it. Also printed: the evaluations each search used, the
audit's counting its search and its shortlist's validation, in models and in episodes.

    python benchmarks/audit.py RUN                  # e.g. a 5-seed dr-worst run
    python benchmarks/audit.py RUN --random 2000 --repeats 1
    python benchmarks/audit.py RUN --box CartPole:gravity=5~15,length=0.5~2.5 --random-key 777
    python benchmarks/audit.py RUN --line CartPole:masscart=0.5~2.5   # another 1-D range
    python benchmarks/audit.py RUN --devices 2 1    # the audit split over 2 devices, then 1
    python benchmarks/audit.py RUN --search-episodes 16 --validation-episodes 128 \
        --final-episodes 384                        # the audit's stages at other sizes
    python benchmarks/audit.py RUN --halve          # half a stage's episodes where returns vary
    python benchmarks/audit.py --smoke              # fresh networks, tiny budgets: it runs
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from robust_options.devices import request_cpu_devices


def cpu_devices_asked(argv: list[str]) -> int | None:
    """The first of ``--devices`` (None: one per core, as eval_sweep.py --attack asks)."""
    early = argparse.ArgumentParser(add_help=False)
    early.add_argument("--devices", type=int, nargs="+", default=None)
    return (early.parse_known_args(argv)[0].devices or [None])[0]


# As many CPU devices as the first count times, before jax starts: one of several CPU
# devices runs slower than a lone one, so each further count is timed in a child process.
request_cpu_devices(cpu_devices_asked(sys.argv[1:]))

from robust_options import algorithms, audit, stats  # noqa: E402
from robust_options.envs import boxes, specs  # noqa: E402
from robust_options.evaluate import check_devices  # noqa: E402

# One 4-D box per task: four fields of the dynamics each (Acrobot's link_length_2 is not in
# its dynamics, as gymnasium's, so the moment of inertia is the fourth).
BOXES = {
    "CartPole": "CartPole:length=0.5~5,masspole=0.05~0.5,masscart=0.5~2,force_mag=5~15",
    "Acrobot": "Acrobot:link_mass_1=1~5,link_mass_2=0.5~2,link_length_1=0.5~1.5,link_moi=0.5~2",
}
# The audit's flags, as eval_sweep.py --attack names them; the audit's defaults by default.
PROTOCOL = ("budget", "search_episodes", "validation_episodes", "final_episodes",
            "fresh_episodes")  # fmt: skip
# The dense grid's worst is picked on this many of the search's episodes, whatever the
# audit's own count: a reference that does not move with the protocol it is compared to.
DENSE_EPISODES = 32
# --smoke: two fresh (untrained) seeds of a small CartPole network.
SMOKE_CONFIG = {"tasks": ("CartPole",), "hidden_size": 16, "buffer_size": 200,
                "batch_size": 8, "learning_starts": 50}  # fmt: skip


def protocol(args: Any) -> dict[str, Any]:
    """The audit's budget, stage sizes and episode rule, as ``audit_run`` takes them."""
    tie_mass = audit.TIE_MASS if args.halve else None
    return {**{name: getattr(args, name) for name in PROTOCOL}, "tie_mass": tie_mass}


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min), {five:.2f} (5 min), {os.cpu_count()} CPUs"


def box_of(spec: str, algorithm: Any) -> tuple[str, boxes.Box]:
    task, b = specs.box_from_spec(spec)
    return task, boxes.Box(algorithm.sets[task].nominal, b.fields, b.lows, b.highs, b.provenance)


def scored(algorithm: Any, state: Any, task: str, box: boxes.Box, values: np.ndarray,
           episodes: int, key: jax.Array, devices: int,
           batch: int = 128) -> np.ndarray:  # fmt: skip
    """``(seeds, n)`` mean returns of the same ``n`` models for every seed, in batches."""
    f = audit.returns_fn(algorithm, task, box, devices=devices)
    keys = jax.random.split(key, episodes)
    seeds = jax.tree.leaves(state)[0].shape[0]
    out = []
    for start in range(0, len(values), batch):
        idx = np.minimum(np.arange(start, start + batch), len(values) - 1)
        chunk = jnp.asarray(np.tile(values[idx], (seeds, 1, 1)))
        out.append(np.asarray(f(state, chunk, keys)).mean(axis=2)[:, : len(values) - start])
    return np.concatenate(out, axis=1)


def paired(algorithm: Any, state: Any, task: str, box: boxes.Box, ours: np.ndarray,
           theirs: np.ndarray, episodes: int, devices: int) -> list[dict[str, Any]]:  # fmt: skip
    """Per seed, its audit's model ``ours[seed]`` and a reference's ``theirs[seed]`` on the
    same ``episodes`` comparison episodes (a stream neither search saw): each mean with a
    95% interval, the paired difference ``ours - theirs`` with its interval, and verdicts:
    ``in_ci`` (ours at or below the reference's upper end: the must-show's test),
    ``diff_ci`` (the difference's lower end at or below 0: not significantly better)."""
    f = audit.returns_fn(algorithm, task, box, devices=devices)
    keys = jax.random.split(jax.random.fold_in(audit.audit_keys(0).fresh, 1), episodes)
    r = np.asarray(f(state, jnp.asarray(np.stack([ours, theirs], axis=1)), keys))
    out = []
    for a, b in zip(r[:, 0], r[:, 1], strict=True):
        ci, ref_ci, diff_ci = (stats.bootstrap_ci(x, np.mean) for x in (a, b, a - b))
        out.append({"ours": (a.mean(), *ci), "theirs": (b.mean(), *ref_ci),
                    "diff": ((a - b).mean(), *diff_ci), "in_ci": a.mean() <= ref_ci[1],
                    "diff_ci": diff_ci[0] <= 0})  # fmt: skip
    return out


def interval(m: tuple[float, float, float]) -> str:
    return f"{m[0]:.2f} [{m[1]:.2f}, {m[2]:.2f}]"


def timed_audit(algorithm: Any, state: Any, task: str, box: boxes.Box, args: Any,
                devices: int) -> tuple[Any, float, float]:  # fmt: skip
    """The audit's result, its first time (after ``jax.clear_caches()``) and the median of
    its ``--repeats - 1`` warm ones, on ``devices`` of this process's devices."""
    jax.clear_caches()
    times = []
    for i in range(args.repeats):
        tic = time.perf_counter()
        result = audit.audit_run(
            algorithm, state, task, box, **protocol(args), lanes=args.lanes, devices=devices,
            log=(lambda line: print(f"  {line}", flush=True)) if i == 0 else None,
        )  # fmt: skip
        times.append(time.perf_counter() - tic)
        print(f"  audit {i + 1}/{args.repeats}, {devices} device(s): {times[-1]:.1f} s "
              f"({load()})", flush=True)  # fmt: skip
    warm = statistics.median(times[1:]) if len(times) > 1 else float("nan")
    return result, times[0], warm


def timed_in_child(task: str, args: Any, devices: int) -> tuple[float, float]:
    """:func:`timed_audit` in a fresh process with ``devices`` CPU devices, all of them used."""
    command = [sys.executable, os.path.abspath(__file__), "--time-only",
               "--tasks", task, "--devices", str(devices), "--repeats", str(args.repeats),
               "--lanes", str(args.lanes)]  # fmt: skip
    command += [f"--{name.replace('_', '-')}={getattr(args, name)}" for name in PROTOCOL]
    command += ["--halve"] if args.halve else []
    command += [f"--box={spec}" for spec in args.box] + (["--smoke"] if args.smoke else [args.run])
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"timing on {devices} device(s) failed:\n{done.stderr[-3000:]}")
    first, warm = done.stdout.strip().splitlines()[-1].split()[-2:]
    return float(first), float(warm)


def timed_audits(algorithm: Any, state: Any, task: str, box: boxes.Box, args: Any) -> Any:
    """The audit timed at each of ``--devices`` in turn: the first count in this process
    (its result returned), each further one in a child process with that many CPU devices;
    each count's times over the first's."""
    result, first, warm = timed_audit(algorithm, state, task, box, args, args.devices[0])
    for devices in args.devices:
        if devices != args.devices[0]:
            first_here, warm_here = timed_in_child(task, args, devices)
        else:
            first_here, warm_here = first, warm
        print(f"  time, {devices} device(s): first (compile included) {first_here:.1f} s, "
              f"median of the rest {warm_here:.1f} s; this over the first count's: first "
              f"{first_here / first:.2f}x, warm {warm_here / warm:.2f}x", flush=True)  # fmt: skip
    return result


def random_comparison(algorithm: Any, state: Any, task: str, box: boxes.Box, result: Any,
                      args: Any) -> None:  # fmt: skip
    keys = audit.audit_keys(0)
    u = np.asarray(jax.random.uniform(jax.random.key(args.random_key), (args.random, box.dims)))
    values = box.values_at_unit(u)  # as evaluated: the params' float32
    tic = time.perf_counter()
    scores = scored(
        algorithm, state, task, box, values, args.random_episodes, keys.search, args.devices[0]
    )
    print(f"  random: {args.random} models per seed in {time.perf_counter() - tic:.1f} s")
    worst = values[np.argmin(scores, axis=1)]
    ours = np.array([list(a.worst.values()) for a in result.seeds])
    compared = paired(
        algorithm, state, task, box, ours, worst, args.compare_episodes, args.devices[0]
    )
    # The audit's cost: its search (the grid's models among them) and the validation of its
    # shortlist and of the grid's worst, its finalists' further episodes among them.
    models = result.budget + result.shortlist + 1
    episodes = round(sum(c.episodes for c in result.stages.values()) / len(result.seeds))
    print(f"  evaluations per seed, audit / random: models {models} / {args.random} = "
          f"{models / args.random:.3f}, episodes {episodes} / {args.random * args.random_episodes}"
          f" = {episodes / (args.random * args.random_episodes):.3f}")  # fmt: skip
    print(f"  seed | audit search ({result.search_episodes} ep.) | audit validation "
          f"({result.validation_episodes} ep., its finalists' {result.final_episodes} more too) | "
          f"random search ({args.random_episodes} ep.) | "
          f"audit fresh ({result.fresh_episodes} ep.) | {result.grid_points}^{box.dims} grid's "
          f"worst, fresh | {args.compare_episodes} comparison episodes: audit, random, audit - "
          f"random (paired) | audit in random's CI or below, difference's CI reaches "
          f"0")  # fmt: skip
    for s, (a, c) in enumerate(zip(result.seeds, compared, strict=True)):
        print(f"  {s} | {a.search_return:.2f} | {a.validation_return:.2f} | {scores[s].min():.2f}"
              f" | {interval((a.fresh_return, *a.fresh_ci))} | {a.grid_fresh_return:.2f} | "
              f"{interval(c['ours'])} | "
              f"{interval(c['theirs'])} | {interval(c['diff'])} | {c['in_ci']}, "
              f"{c['diff_ci']}")  # fmt: skip
        print(
            f"      audit worst {a.worst}; random worst "
            f"{dict(zip(box.fields, np.round(worst[s], 4).tolist(), strict=True))}"
        )
    beaten = [c["in_ci"] for c in compared]
    print(f"  audit in random's interval or below: {sum(beaten)}/{len(beaten)} seeds")


def dense_comparison(algorithm: Any, state: Any, task: str, line: str | None, args: Any) -> None:
    nominal = algorithm.sets[task].nominal
    box = box_of(line, algorithm)[1] if line else boxes.paper_box(task, nominal)
    devices = args.devices[0]
    result = audit.audit_run(algorithm, state, task, box, **protocol(args), lanes=args.lanes,
                             devices=devices)  # fmt: skip
    keys = audit.audit_keys(0)
    dense = np.linspace(*box.bounds[box.fields[0]], 100)[:, None]
    on_search = scored(algorithm, state, task, box, dense, DENSE_EPISODES, keys.search, devices)
    on_fresh = scored(algorithm, state, task, box, dense, args.fresh_episodes, keys.fresh, devices)
    picked = dense[np.argmin(on_search, axis=1)]
    ours = np.array([list(a.worst.values()) for a in result.seeds])
    compared = paired(algorithm, state, task, box, ours, picked, args.compare_episodes, devices)
    print(
        f"  1-D {box}: seed | audit model, fresh ({result.fresh_episodes} ep.) | dense worst "
        f"(picked on {DENSE_EPISODES} search episodes) | {args.compare_episodes} comparison "
        f"episodes: audit, dense, audit - dense (paired) | dense min over {args.fresh_episodes} "
        "fresh episodes | "
        "audit in dense's CI or below, difference's CI reaches 0, audit's fresh CI reaches "
        "the fresh min"
    )
    for s, (a, c) in enumerate(zip(result.seeds, compared, strict=True)):
        print(f"  {s} | {a.worst[box.fields[0]]:.4f}: {interval((a.fresh_return, *a.fresh_ci))} "
              f"| {picked[s, 0]:.4f} | {interval(c['ours'])} | {interval(c['theirs'])} | "
              f"{interval(c['diff'])} | {on_fresh[s].min():.2f} | {c['in_ci']}, {c['diff_ci']}, "
              f"{a.fresh_ci[0] <= on_fresh[s].min()}")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("run", nargs="?", help="a run directory written by train.py")
    parser.add_argument("--budget", type=int, default=audit.DEFAULT_BUDGET)
    parser.add_argument("--search-episodes", type=int, default=audit.SEARCH_EPISODES)
    parser.add_argument("--validation-episodes", type=int, default=audit.VALIDATION_EPISODES)
    parser.add_argument("--final-episodes", type=int, default=audit.FINAL_EPISODES)
    parser.add_argument(
        "--halve", action="store_true",
        help="the audit scores a model on half a stage's episodes where its returns vary "
        "(default: every model on every episode)",
    )  # fmt: skip
    parser.add_argument("--random", type=int, default=10_000, help="random models per seed")
    parser.add_argument(
        "--random-episodes", type=int, default=16, help="search episodes per random model"
    )
    parser.add_argument("--fresh-episodes", type=int, default=100)
    parser.add_argument(
        "--compare-episodes", type=int, default=1000,
        help="episodes on which the audit's model and each reference's are compared",
    )  # fmt: skip
    parser.add_argument("--random-key", type=int, default=12345, help="seed of the random draw")
    parser.add_argument(
        "--box", action="append", default=[], metavar="TASK:field=lo~hi,...",
        help="a task's 4-D box instead of the default (repeatable, one per task)",
    )  # fmt: skip
    parser.add_argument(
        "--line", action="append", default=[], metavar="TASK:field=lo~hi",
        help="a task's 1-D range instead of the paper's (repeatable, one per task)",
    )  # fmt: skip
    parser.add_argument("--repeats", type=int, default=3, help="timed audits per box")
    parser.add_argument(
        "--lanes", type=int, default=audit.LANES, help="the audit's episodes side by side per seed"
    )
    parser.add_argument(
        "--devices", type=int, nargs="+", default=None,
        help="device counts the audit is timed at, in turn (default: all jax has, one per "
        "core); the first also runs the comparisons",
    )  # fmt: skip
    parser.add_argument("--tasks", nargs="*", default=None, help="default: the run's")
    parser.add_argument("--smoke", action="store_true", help="fresh networks, tiny budgets")
    parser.add_argument(
        "--time-only", action="store_true", help="only time the audit at the one --devices"
    )
    args = parser.parse_args(argv)
    box_specs, lines = dict(BOXES), {}  # lines: a task's 1-D range, where not the paper's
    for flag, given, into in (("--box", args.box, box_specs), ("--line", args.line, lines)):
        for spec in given:
            try:
                task, box = specs.box_from_spec(spec)
            except ValueError as error:
                parser.error(f"{flag} {spec!r}: {error}")
            if flag == "--line" and box.dims != 1:
                parser.error(f"--line {spec!r}: a line has one field, not {box.dims}")
            into[task] = spec
    for name in (*PROTOCOL, "random", "random_episodes", "compare_episodes", "repeats",
                 "lanes"):  # fmt: skip
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    args.devices = args.devices or [audit.default_devices(args.lanes)]
    bad = [d for d in args.devices if d < 1]
    if bad:
        parser.error(f"--devices must be >= 1, got {bad[0]}")
    try:
        check_devices(args.devices[0])  # this process has as many; each child its own count
    except ValueError as error:
        parser.error(f"--devices: {error}")
    if args.smoke:
        algorithm = algorithms.make_train("dqn", SMOKE_CONFIG)
        state = jax.jit(jax.vmap(algorithm.start))(jax.random.split(jax.random.key(0), 2))
        record = {"algo": "dqn (fresh, --smoke)"}
        args.run, args.budget, args.random, args.fresh_episodes, args.repeats = (
            "--smoke",
            40,
            64,
            4,
            2,
        )
        args.compare_episodes = 8
    elif not args.run:
        parser.error("give a run directory (or --smoke)")
    else:
        algorithm, state, record = algorithms.restore(args.run)
    seeds = jax.tree.leaves(state)[0].shape[0]
    print(
        f"{args.run}: {record['algo']}, {seeds} seeds; budget {args.budget} per seed, "
        f"{'halving where returns vary' if args.halve else 'every episode'}, "
        f"{args.lanes} lanes over {args.devices} device(s); "
        f"jax {jax.__version__}, {jax.devices()[0].platform}; {load()}"
    )
    for task in args.tasks or algorithm.tasks:
        task, box = box_of(box_specs[task], algorithm)
        print(f"{task} {box}", flush=True)
        if args.time_only:
            _, first, warm = timed_audit(algorithm, state, task, box, args, args.devices[0])
            print(f"first, warm: {first} {warm}")
            continue
        result = timed_audits(algorithm, state, task, box, args)
        random_comparison(algorithm, state, task, box, result, args)
        dense_comparison(algorithm, state, task, lines.get(task), args)
        print(f"  ({load()})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
