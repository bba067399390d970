"""Robustness sweeps of saved runs: every seed, over grids of models, 100 episodes each.

    python eval_sweep.py runs/rodqn runs/odqn runs/dqn --out sweeps/deep
    python eval_sweep.py runs/asap --grid CartPole:length=0.5:5:19,masspole=0.05:0.5:4
    python eval_sweep.py runs/rodqn --grid Acrobot:link_mass_1=1:5.5:10,link_mass_2=1/2/3
    python eval_sweep.py --smoke     # trains a tiny run in a temporary directory, sweeps it
    python eval_sweep.py runs/rodqn --attack CartPole:length=0.5~5,masspole=0.05~0.5 --budget 640
    python eval_sweep.py runs/odqn --attack CartPole:length=0.5~5 --reference-run runs/universal

Default grids are the paper's (each task's ``envs.TASKS[task].grid``): pole half-lengths
0.5-5.0 m for CartPole, link-1 masses 1.0-5.5 kg for Acrobot, 10 points each. Writes into
``--out``: ``sweep.csv`` (one row per agent, seed, task and setting), ``summary.csv`` and
``summary.md`` (per agent and task: nominal return, grid mean, worst case, CVaR 10%,
fraction solved, IQM over seeds with a 95% bootstrap interval), and figures (return vs
parameter for 1-D grids, heatmaps for 2-D grids). ``--reference`` (a table written by
``experiments/oracle.py``, e.g. ``docs/oracle.json``) adds each setting's reference
return and the agent's fraction of it to ``sweep.csv`` and draws it on the figures.
``--reference-run REF`` sweeps that run on the same grids and episodes and adds, per
setting, its return, the best mean return among it and every agent swept
(``best_return``) and the regret (``best_return`` minus the agent's; the summary's
``max_regret`` is its largest mean over seeds): a weak reference cannot hide a gap.
Everything is checked before anything runs, and the outputs appear together at the end:
a failed sweep leaves nothing behind. A run imports its own plugins (where a plugin file
is gone, from the run's copy); ``--plugins MODULE_OR_FILE ...`` imports more first.

``--attack TASK:field=lo~hi[,field=lo~hi...]`` (repeatable) audits instead of sweeping:
for every seed it searches the box for the worst fixed model (CMA-ES, ``--budget`` models
per seed, each scored on the same ``--search-episodes`` episodes; its best distinct
models and the grid's worst re-scored on ``--validation-episodes`` other episodes, the
worst few of those on ``--final-episodes`` more; ``--halve``: each model on half of a
stage's episodes where its returns vary; up to ``--lanes`` episodes stepped
side by side per seed, split over ``--devices`` devices: on a CPU one per core), and
writes into ``--out`` ``audit.csv`` (per agent, task and seed: the model found, its mean return on
``--episodes`` fresh episodes with a 95% interval, the box's per-axis grid's worst beside
it), ``audit.json`` (the same, the box and each search's progress), ``audit.md`` (the
table) and per task figures of the searches' progress and of where the models they scored
lie (:mod:`robust_options.audit`). With ``--reference-run REF`` it searches each seed's
model of largest regret instead: REF's mean return over its seeds minus the seed's, on
common episodes, every stage as above (no ``--halve``); the files name REF and give, for
the model found, the seed's and REF's returns on the fresh episodes and the regret with a
95% interval of the paired per-episode difference.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import tempfile
import time
from collections.abc import Sequence

from robust_options.config import BAD_INPUT
from robust_options.devices import request_cpu_devices
from robust_options.evaluate import check_devices
from robust_options.staged import refuse_existing, staged_output

# Importing robust_options.envs starts jax's backend, after which its CPU device count is
# fixed. So that main() can first set that count from its own argv, the modules that import
# envs are imported inside the functions that use them: importing this changes nothing.

# train.py flags of the tiny run --smoke sweeps (experiments/deep_runs.py trains the same).
SMOKE_TRAIN = ["--algo=rodqn", "--seeds=2", "--total-episodes=3000", "--max-steps=200",
               "--chunk-steps=100", "--learning-starts=50", "--buffer-size=200", "--batch-size=8",
               "--hidden-size=16", "--num-models=2", "--eval-episodes=2"]  # fmt: skip
REFUSED = (ValueError, FileNotFoundError, FileExistsError)  # "error: ...", exit status 2
log = functools.partial(print, flush=True)  # the progress lines


def cpu_devices_wanted(argv: Sequence[str]) -> int | None:
    """The CPU devices to ask jax for, read before jax starts: an audit's ``--devices`` (None:
    one per core); 1 for a sweep, which runs faster on a lone device than on one of several."""
    early = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    early.add_argument("--attack", action="append")
    early.add_argument("--devices")
    known = early.parse_known_args(list(argv))[0]
    if not known.attack:
        return 1
    return int(known.devices) if (known.devices or "").isdigit() else None


# fmt: off
def build_parser() -> argparse.ArgumentParser:
    """The parser of the runs, the sweep's flags and the audit's (each None unless given)."""
    from robust_options import audit

    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add = parser.add_argument
    add("runs", nargs="*", help="run directories written by train.py")
    add("--grid", action="append", default=None,
        help="TASK:field=lo:hi:n[,field=v1/v2/...] (repeatable; default: the paper's grids)")
    add("--episodes", type=int, default=100, help="episodes per setting")
    add("--seed", type=int, default=0, help="key of the episodes (shared: CRN)")
    add("--out", default="sweeps/latest", help="output directory (default: sweeps/latest)")
    add("--reference", default=None, help="a per-setting reference table (experiments/oracle.py)")
    add("--reference-run", default=None, metavar="RUN",
        help="a run swept on the same grids and episodes: each setting's regret, the best "
        "mean return there among it and every agent swept, minus the agent's; with --attack, "
        "the audit searches for each seed's largest regret, this run's mean return over its "
        "seeds minus the seed's")
    add("--overwrite", action="store_true", help="replace an existing --out")
    add("--max-batch", type=int, default=1 << 18, help="most episodes in one compiled call")
    add("--smoke", action="store_true", help="sweep a tiny run of its own, 2 episodes (no runs)")
    add("--plugins", nargs="+", default=[], metavar="MODULE_OR_FILE",
        help="modules or .py files that register tasks, imported before the runs (a run "
        "imports its own plugins: from their paths, or the run's copies where the paths are "
        "gone; give one here when a run's plugin module is not on the import path)")
    add = parser.add_argument_group("audit (--attack)").add_argument
    add("--attack", action="append", default=None,
        help="TASK:field=lo~hi[,field=lo~hi...]: audit instead of sweeping, searching the box "
        "for each seed's worst model (with --reference-run, its model of largest regret; "
        "repeatable; the old lo:hi still reads, deprecated)")
    add("--budget", type=int, default=None,
        help=f"models the audit evaluates per seed (default {audit.DEFAULT_BUDGET})")
    add("--search-episodes", type=int, default=None,
        help=f"episodes that score each candidate model (default {audit.SEARCH_EPISODES})")
    add("--validation-episodes", type=int, default=None,
        help="episodes that re-score each of the search's best distinct models and the grid's "
        f"worst (default {audit.VALIDATION_EPISODES})")
    add("--final-episodes", type=int, default=None, help="further episodes that re-score the "
        f"{audit.FINALISTS} worst of the validation (default {audit.FINAL_EPISODES})")
    add("--halve", action="store_true",
        help="score a model on half of a stage's episodes where its returns vary, on all where "
        "they are tied (faster where returns vary; default: every model on every episode; see "
        "robust_options.audit; not with --reference-run)")
    add("--lanes", type=int, default=None,
        help=f"most episodes the audit steps side by side per seed (default {audit.LANES}; a "
        "larger stage runs as a queue about 32 episodes deep; the best count is the hardware's)")
    add("--devices", type=int, default=None, help="devices the audit splits those lanes over "
        "(default: all jax has, on a CPU one per core)")
    return parser
# fmt: on


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    """The flags of ``argv`` (default ``sys.argv[1:]``), the audit's defaults set, checked
    (``parser.error``: no runs, audit flags without ``--attack``, sweep flags with it, ...)."""
    from robust_options import audit, audit_runs

    p = build_parser()
    args = p.parse_args(argv)
    if not args.runs and not args.smoke:
        p.error("give run directories (or --smoke)")
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1, got {args.episodes}")
    if args.max_batch < 1:
        p.error(f"--max-batch must be >= 1, got {args.max_batch}")
    given = [getattr(args, n) is not None for n in [*audit_runs.COUNTS, "devices"]]
    if not args.attack and (any(given) or args.halve):
        p.error("--budget, --search-episodes, --validation-episodes, --final-episodes, "
                "--halve, --lanes and --devices belong to --attack")  # fmt: skip
    if args.attack and (args.grid or args.reference):
        p.error("--attack audits boxes; it takes no --grid or --reference")
    if args.attack and args.reference_run and args.halve:
        p.error("--halve ties returns at the task's floor, which a regret has not: an audit "
                "by regret (--reference-run) scores every model on every episode")  # fmt: skip
    for name, default in audit_runs.COUNTS.items():
        if getattr(args, name) is None:
            setattr(args, name, default)
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.attack:
        args.devices = audit.default_devices(args.lanes) if args.devices is None else args.devices
        try:
            check_devices(args.devices)
        except ValueError as err:
            p.error(f"--devices: {err}")
    return args


def refused(err: Exception | str) -> int:
    """Prints ``error: err`` to stderr; the exit status of bad input."""
    print(f"error: {err}", file=sys.stderr)
    return BAD_INPUT


def main(argv: Sequence[str] | None = None) -> int:
    """Sweeps (or, with ``--attack``, audits) the runs of ``argv``; the exit status. Sets the
    CPU devices jax starts with from ``argv`` first, unless jax started before the call."""
    argv = sys.argv[1:] if argv is None else list(argv)
    request_cpu_devices(cpu_devices_wanted(argv))
    args = parse_args(argv)
    if not args.smoke:
        return run(args)
    import train

    with tempfile.TemporaryDirectory() as tmp:
        run_dir = os.path.join(tmp, "rodqn")
        if train.main([*SMOKE_TRAIN, "--out", run_dir]) != 0:
            return 1
        args.runs, args.episodes, args.out = [run_dir], 2, os.path.join(tmp, "sweep")
        return run(args)


def run(args: argparse.Namespace) -> int:
    """Sweeps the runs of ``args`` (:mod:`robust_options.sweep_report`); the exit status."""
    if args.attack:
        return attack(args)
    from robust_options import sweep_report as report

    try:
        refuse_existing(args.out, overwrite=args.overwrite)
        plan = report.prepare(args.runs, plugins=args.plugins, grids=args.grid,
                              reference=args.reference,
                              reference_run=args.reference_run)  # fmt: skip
        tic = time.perf_counter()
        swept = report.sweep_runs(plan, episodes=args.episodes, seed=args.seed,
                                  max_batch=args.max_batch, log=log)  # fmt: skip
    except REFUSED as err:
        return refused(err)
    if not swept.rows:
        return refused("no run learned a task of the grids given")
    with staged_output(args.out, overwrite=args.overwrite, prefix=".sweep-") as staging:
        report.write(staging, plan, swept)
    print(report.markdown_table(swept.table))
    print(f"swept {len(plan.restored)} run(s) in {time.perf_counter() - tic:.1f} s; results in "
          f"{os.path.abspath(args.out)}")  # fmt: skip
    return 0


def attack(args: argparse.Namespace) -> int:
    """Audits every seed of the runs of ``args`` on each ``--attack`` box (by regret against a
    ``--reference-run``; :mod:`robust_options.audit_runs`), all checked first; the exit status."""
    from robust_options import audit_runs

    try:
        refuse_existing(args.out, overwrite=args.overwrite)
        plan = audit_runs.prepare(args.runs, args.attack, plugins=args.plugins,
                                  reference_run=args.reference_run)  # fmt: skip
    except REFUSED as err:
        return refused(err)
    if not plan.jobs:
        return refused("no run learned a task of the boxes given")
    tic = time.perf_counter()
    results = audit_runs.audit_runs(
        plan, episodes=args.episodes, halve=args.halve, devices=args.devices, seed=args.seed,
        log=log, **{name: getattr(args, name) for name in audit_runs.COUNTS},
    )  # fmt: skip
    with staged_output(args.out, overwrite=args.overwrite, prefix=".audit-") as staging:
        audit_runs.write(staging, plan, results)
    print(f"audited {len(plan.jobs)} (run, box) pair(s) in {time.perf_counter() - tic:.1f} s; "
          f"results in {os.path.abspath(args.out)}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
