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
import csv
import dataclasses
import json
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from robust_options.config import BAD_INPUT
from robust_options.devices import request_cpu_devices
from robust_options.evaluate import check_devices
from robust_options.staged import refuse_existing, staged_output

# Importing robust_options.envs starts jax's backend (its params constants are arrays),
# after which its CPU device count is fixed. So that main() can first set that count from
# its own argv, the modules that import envs are imported inside the functions that use
# them, and importing this script changes nothing.
if TYPE_CHECKING:
    from robust_options import audit, sweep

# train.py flags of the tiny run --smoke sweeps (experiments/deep_runs.py trains the same).
SMOKE_TRAIN = ["--algo=rodqn", "--seeds=2", "--total-episodes=3000", "--max-steps=200",
               "--chunk-steps=100", "--learning-starts=50", "--buffer-size=200",
               "--batch-size=8", "--hidden-size=16", "--num-models=2",
               "--eval-episodes=2"]  # fmt: skip


def cpu_devices_wanted(argv: Sequence[str]) -> int | None:
    """The CPU devices to ask jax for: an audit's ``--devices`` (None: one per core); 1 for
    a sweep, which runs on one device, and a lone device runs faster than one of several.
    Read before jax starts; :func:`parse_args` checks the flags."""
    early = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    early.add_argument("--attack", action="append")
    early.add_argument("--devices")
    known = early.parse_known_args(list(argv))[0]
    if not known.attack:
        return 1
    return int(known.devices) if (known.devices or "").isdigit() else None


def sweep_parser() -> argparse.ArgumentParser:
    """The parser of the runs and of the sweep's flags (the audit's are added to it)."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("runs", nargs="*", help="run directories written by train.py")
    parser.add_argument(
        "--grid",
        action="append",
        default=None,
        help="TASK:field=lo:hi:n[,field=v1/v2/...] (repeatable; default: the paper's grids)",
    )
    parser.add_argument("--episodes", type=int, default=100, help="episodes per setting")
    parser.add_argument("--seed", type=int, default=0, help="key of the episodes (shared: CRN)")
    parser.add_argument(
        "--out", default="sweeps/latest", help="output directory (default: sweeps/latest)"
    )
    parser.add_argument(
        "--reference", default=None, help="a per-setting reference table (experiments/oracle.py)"
    )
    parser.add_argument(
        "--reference-run",
        default=None,
        metavar="RUN",
        help="a run swept on the same grids and episodes: each setting's regret, the best "
        "mean return there among it and every agent swept, minus the agent's; with --attack, "
        "the audit searches for each seed's largest regret, this run's mean return over its "
        "seeds minus the seed's",
    )
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    parser.add_argument(
        "--max-batch", type=int, default=1 << 18, help="most episodes in one compiled call"
    )
    parser.add_argument(
        "--smoke", action="store_true", help="sweep a tiny run of its own, 2 episodes (no runs)"
    )
    parser.add_argument(
        "--plugins",
        nargs="+",
        default=[],
        metavar="MODULE_OR_FILE",
        help="modules or .py files that register tasks, imported before the runs (a run "
        "imports its own plugins: from their paths, or the run's copies where the paths are "
        "gone; give one here when a run's plugin module is not on the import path)",
    )
    return parser


def audit_defaults() -> dict[str, int]:
    """The audit's counted flags (``args`` attribute names) and their defaults."""
    from robust_options import audit

    return {"budget": audit.DEFAULT_BUDGET, "search_episodes": audit.SEARCH_EPISODES,
            "validation_episodes": audit.VALIDATION_EPISODES,
            "final_episodes": audit.FINAL_EPISODES, "lanes": audit.LANES}  # fmt: skip


def add_audit_flags(parser: argparse.ArgumentParser) -> None:
    """``--attack`` and the flags that only an audit takes (each None unless given)."""
    from robust_options import audit

    group = parser.add_argument_group("audit (--attack)")
    group.add_argument(
        "--attack",
        action="append",
        default=None,
        help="TASK:field=lo~hi[,field=lo~hi...]: audit instead of sweeping, searching the box "
        "for each seed's worst model (with --reference-run, its model of largest regret; "
        "repeatable; the old lo:hi still reads, deprecated)",
    )
    group.add_argument(
        "--budget",
        type=int,
        default=None,
        help=f"models the audit evaluates per seed (default {audit.DEFAULT_BUDGET})",
    )
    group.add_argument(
        "--search-episodes",
        type=int,
        default=None,
        help=f"episodes that score each candidate model (default {audit.SEARCH_EPISODES})",
    )
    group.add_argument(
        "--validation-episodes",
        type=int,
        default=None,
        help="episodes that re-score each of the search's best distinct models and the grid's "
        "worst (default "
        f"{audit.VALIDATION_EPISODES})",
    )
    group.add_argument(
        "--final-episodes",
        type=int,
        default=None,
        help=f"further episodes that re-score the {audit.FINALISTS} worst of the validation "
        f"(default {audit.FINAL_EPISODES})",
    )
    group.add_argument(
        "--halve",
        action="store_true",
        help="score a model on half of a stage's episodes where its returns vary, on all where "
        "they are tied (faster where returns vary; default: every model on every episode; see "
        "robust_options.audit; not with --reference-run)",
    )
    group.add_argument(
        "--lanes",
        type=int,
        default=None,
        help=f"most episodes the audit steps side by side per seed (default {audit.LANES}; a "
        "larger stage runs as a queue about 32 episodes deep; the best count is the hardware's)",
    )
    group.add_argument(
        "--devices",
        type=int,
        default=None,
        help="devices the audit splits those lanes over (default: all jax has, on a CPU one "
        "per core)",
    )


def check_sweep_flags(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuses (``parser.error``) a sweep without runs or with a count below 1."""
    if not args.runs and not args.smoke:
        parser.error("give run directories (or --smoke)")
    if args.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    if args.max_batch < 1:
        parser.error(f"--max-batch must be >= 1, got {args.max_batch}")


def check_audit_flags(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Refuses audit flags without ``--attack`` and sweep flags with it, fills in the audit's
    defaults and checks each count; ``--devices`` must be devices jax has."""
    from robust_options import audit

    defaults = audit_defaults()
    given = [getattr(args, n) is not None for n in [*defaults, "devices"]]
    if not args.attack and (any(given) or args.halve):
        parser.error(
            "--budget, --search-episodes, --validation-episodes, --final-episodes, "
            "--halve, --lanes and --devices belong to --attack"
        )
    if args.attack and (args.grid or args.reference):
        parser.error("--attack audits boxes; it takes no --grid or --reference")
    if args.attack and args.reference_run and args.halve:
        parser.error("--halve ties returns at the task's floor, which a regret has not: "
                     "an audit by regret (--reference-run) scores every model on every "
                     "episode")  # fmt: skip
    for name, default in defaults.items():
        if getattr(args, name) is None:
            setattr(args, name, default)
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.attack:
        args.devices = audit.default_devices(args.lanes) if args.devices is None else args.devices
        try:
            check_devices(args.devices)
        except ValueError as err:
            parser.error(f"--devices: {err}")


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    """The flags of ``argv`` (default ``sys.argv[1:]``), checked, the audit's defaults set."""
    parser = sweep_parser()
    add_audit_flags(parser)
    args = parser.parse_args(argv)
    check_sweep_flags(parser, args)
    check_audit_flags(parser, args)
    return args


def agent_names(runs: Sequence[str]) -> list[str]:
    """The run directories' base names, or their paths where base names collide."""
    names = [os.path.basename(os.path.normpath(r)) for r in runs]
    pairs = zip(names, runs, strict=True)
    return [n if names.count(n) == 1 else os.path.normpath(r) for n, r in pairs]


def read_reference(path: str) -> dict[str, tuple[str, dict[float, float]]]:
    """``task -> (field, {value: mean return})`` from an ``experiments/oracle.py`` table."""
    try:
        with open(path) as f:
            tasks = json.load(f)["tasks"]
        return {
            task: (
                t["field"],
                dict(zip(map(float, t["values"]), map(float, t["mean"]), strict=True)),
            )
            for task, t in tasks.items()
        }
    except (OSError, KeyError, TypeError, ValueError) as err:
        raise ValueError(f"--reference {path} is not a reference table ({err!r})") from None


def with_reference(rows: list[dict], reference: dict) -> list[dict]:
    """``rows`` plus, where a row's 1-D setting is in the reference, its reference return
    and the row's mean return as a fraction of it (of its distance from the worst return
    where returns are negative: ``fraction = ref / mean`` for Acrobot's step costs)."""
    from robust_options.envs import GRID_DECIMALS  # grid values are keyed at this rounding

    out = []
    for row in rows:
        field, table = reference.get(row["task"], (None, {}))
        value = row.get(field)
        ref = table.get(round(float(value), GRID_DECIMALS)) if value not in (None, "") else None
        if ref is None:
            out.append(row)
            continue
        mean = row["mean_return"]
        fraction = mean / ref if ref > 0 else ref / mean
        out.append({**row, "reference_return": ref, "fraction_of_reference": fraction})
    return out


def write_csv(path: str, rows: list[dict]) -> None:
    fields = list(dict.fromkeys(k for row in rows for k in row))
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)


def markdown_table(rows: list[dict]) -> str:
    columns = ["agent", "task", "nominal_return", "grid_mean", "worst_case", "cvar_10",
               "solved_fraction", "iqm", "iqm_95_ci", "seeds"]  # fmt: skip
    columns += [c for c in ("max_regret", "worst_seed_regret") if any(c in r for r in rows)]
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for r in rows:
        cells = {"max_regret": "", "worst_seed_regret": "", **r,
                 "iqm_95_ci": f"[{r['iqm_ci_low']:.1f}, {r['iqm_ci_high']:.1f}]"}  # fmt: skip
        lines.append(
            "| " + " | ".join(
                f"{cells[c]:.3g}" if isinstance(cells[c], float) else str(cells[c]) for c in columns
            ) + " |"
        )  # fmt: skip
    return "\n".join(lines) + "\n"


def episode_steps(restored: dict) -> dict[str, dict[str, int]]:
    """``agent -> task -> episode length`` of the nominal model each run was swept around."""
    return {
        agent: {
            task: int(np.max(s.nominal.max_steps_in_episode))
            for task, s in built.trainer.uncertainty.items()
        }
        for agent, (built, _, _) in restored.items()
    }


def return_range(s: sweep.TaskSweep, steps: int) -> tuple[float, float]:
    """The span of a sweep's returns: its task's over the longest episode of the grid (the
    run's ``steps`` unless the grid varies ``max_steps_in_episode``)."""
    from robust_options import envs

    longest = max([steps, *s.settings.get("max_steps_in_episode", [])])
    return envs.TASKS[s.task].return_range(int(longest))


def figures(
    out: str,
    sweeps: dict[str, list[sweep.TaskSweep]],
    reference: dict | None = None,
    steps: dict[str, dict[str, int]] | None = None,
) -> None:
    """Return against the field for 1-D grids (every agent in one figure), a heatmap per
    agent for 2-D grids; value axes span the task's return range over ``steps`` (``agent
    -> task -> episode length``; default: each task's default params)."""
    from robust_options import envs, plots

    by_task: dict[tuple[str, tuple[str, ...]], dict[str, sweep.TaskSweep]] = {}
    for agent, task_sweeps in sweeps.items():
        for s in task_sweeps:
            by_task.setdefault((s.task, tuple(s.axes)), {})[agent] = s
    for (task, fields), agents in by_task.items():
        spec = envs.TASKS[task]
        default = int(envs.make(task).default_params.max_steps_in_episode)
        ranges = {a: return_range(s, (steps or {}).get(a, {}).get(task, default))
                  for a, s in agents.items()}  # fmt: skip
        episodes = {s.returns.shape[2] for s in agents.values()}
        per = f" over {episodes.pop()} episodes" if len(episodes) == 1 else ""
        if len(fields) == 1:
            curves = {a: (s.settings[fields[0]], s.returns.mean(axis=2)) for a, s in agents.items()}
            path = os.path.join(out, f"{task}_{fields[0]}.png")
            field, table = (reference or {}).get(task, (None, {}))
            line = None
            if field == fields[0] and table:
                line = (np.array(list(table)), np.array(list(table.values())), "oracle")
            span = (min(r[0] for r in ranges.values()), max(r[1] for r in ranges.values()))
            plots.sweep_curves(
                curves, plots.axis_label(spec, fields[0]), task, path, span,
                ylabel=f"mean return{per}", solved=spec.solved, reference=line,
            )  # fmt: skip
        elif len(fields) == 2:
            labels = (plots.axis_label(spec, fields[0]), plots.axis_label(spec, fields[1]))
            for agent, s in agents.items():
                shape = (len(s.axes[fields[0]]), len(s.axes[fields[1]]))
                values = s.returns.mean(axis=(0, 2)).reshape(shape)
                path = os.path.join(out, f"{task}_{fields[0]}_x_{fields[1]}_{agent}.png")
                seeds = s.returns.shape[0]
                plots.sweep_heatmap(
                    s.axes[fields[0]], s.axes[fields[1]], values, labels,
                    f"{task}: {agent}", path, ranges[agent], solved=spec.solved,
                    colorbar_label=f"mean return{per}, {seeds} seeds",
                )  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    """Sweeps (or, with ``--attack``, audits) the runs of ``argv``; the exit status.

    The CPU devices jax starts with are set from ``argv`` first (:func:`cpu_devices_wanted`);
    once jax has started (in this process, before the call) they stay as they are.
    """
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


def restore_runs(args: argparse.Namespace) -> dict[str, tuple]:
    """``agent name -> algorithms.restore(run)`` for every run of ``args``, after the
    ``--plugins``. Restoring a run imports its plugins, which register the custom tasks
    that a grid or box may name."""
    from robust_options import algorithms
    from robust_options.config import import_plugin

    for plugin in args.plugins:
        import_plugin(plugin)
    names = agent_names(args.runs)
    return {n: algorithms.restore(r) for n, r in zip(names, args.runs, strict=True)}


def sweep_runs(
    args: argparse.Namespace, restored: dict[str, tuple], grids: list | None
) -> tuple[list[dict], dict[str, list[sweep.TaskSweep]]]:
    """Every restored run on each grid (default: the paper's) of a task it learned:
    ``(summary rows, agent -> sweeps)``."""
    from robust_options import sweep

    table, sweeps = [], {}
    for agent, (built, state, _) in restored.items():
        task_grids = grids or [(t, sweep.paper_grid(t)) for t in built.trainer.tasks]
        sweeps[agent] = []
        for task, axes in task_grids:
            if task not in built.trainer.tasks:
                continue
            s = sweep.evaluate_run(
                built, state, task, axes, episodes=args.episodes, seed=args.seed,
                max_batch=args.max_batch,
            )  # fmt: skip
            sweeps[agent].append(s)
            table.append({"agent": agent, "task": task, **sweep.summary(s, args.seed)})
            print(f"{agent} on {task}: {table[-1]['grid_mean']:.1f} mean over the grid", flush=True)
    return table, sweeps


def restore_reference_run(
    args: argparse.Namespace, restored: dict[str, tuple], grids: list | None
) -> tuple | None:
    """``algorithms.restore(--reference-run)`` (``None`` without one), checked to have
    learned every task that will be swept or audited (``grids``: ``(task, grid or box)``
    pairs, ``None``: every task the runs learned)."""
    from robust_options import algorithms

    if args.reference_run is None:
        return None
    reference = algorithms.restore(args.reference_run)
    learned = reference[0].trainer.tasks
    for built, _, _ in restored.values():
        swept = [t for t in built.trainer.tasks if grids is None or t in dict(grids)]
        missing = [t for t in swept if t not in learned]
        if missing:
            raise ValueError(
                f"--reference-run {args.reference_run} learned {list(learned)}, not {missing}"
            )
    return reference


def regrets_against_run(
    reference_run: tuple, sweeps: dict[str, list[sweep.TaskSweep]], args: argparse.Namespace
) -> dict[str, sweep.Regret]:
    """``task -> regret`` of every swept agent against the reference run (restored), itself
    swept on each task's grid with the same episodes."""
    from robust_options import sweep

    built, state, _ = reference_run
    by_task: dict[str, dict[str, sweep.TaskSweep]] = {}
    for agent, task_sweeps in sweeps.items():
        for s in task_sweeps:
            by_task.setdefault(s.task, {})[agent] = s
    regrets = {}
    for task, agents in by_task.items():
        axes = next(iter(agents.values())).axes
        reference = sweep.evaluate_run(
            built, state, task, axes, episodes=args.episodes, seed=args.seed,
            max_batch=args.max_batch,
        )  # fmt: skip
        regrets[task] = sweep.regret(agents, reference)
        worst = max(agents, key=lambda a: regrets[task].per_agent[a].mean(axis=0).max())
        print(f"reference run on {task}: {reference.returns.mean():.1f} mean over the grid; "
              f"largest regret {regrets[task].per_agent[worst].mean(axis=0).max():.1f} "
              f"({worst})", flush=True)  # fmt: skip
    return regrets


def tidy(
    restored: dict[str, tuple],
    sweeps: dict[str, list[sweep.TaskSweep]],
    regrets: dict[str, sweep.Regret],
) -> list[dict]:
    """Every agent's rows per (seed, setting), with the regret columns where a reference
    run was swept on the task."""
    from robust_options import sweep

    rows = []
    for agent, (_, _, record) in restored.items():
        for s in sweeps[agent]:
            r, extra = regrets.get(s.task), None
            if r is not None:
                shape = r.per_agent[agent].shape
                extra = {
                    "reference_run_return": np.broadcast_to(r.reference, shape),
                    "best_return": np.broadcast_to(r.best, shape),
                    "regret": r.per_agent[agent],
                }
            rows += sweep.tidy_rows(agent, record["algo"], s, extra)
    return rows


def run(args: argparse.Namespace) -> int:
    """Sweeps the runs of ``args``; the exit status."""
    if args.attack:
        return attack(args)
    from robust_options import sweep

    try:
        refuse_existing(args.out, overwrite=args.overwrite)
        reference = read_reference(args.reference) if args.reference else None
        restored = restore_runs(args)
        grids = [sweep.parse_grid(g) for g in args.grid] if args.grid else None
        reference_run = restore_reference_run(args, restored, grids)
        tic = time.perf_counter()
        table, sweeps = sweep_runs(args, restored, grids)
        regrets = regrets_against_run(reference_run, sweeps, args) if reference_run else {}
    except (ValueError, FileNotFoundError, FileExistsError) as err:
        print(f"error: {err}", file=sys.stderr)
        return BAD_INPUT
    for row in table:
        if row["task"] in regrets:
            row.update(sweep.regret_summary(regrets[row["task"]].per_agent[row["agent"]]))
    rows = tidy(restored, sweeps, regrets)
    if not rows:
        print("error: no run learned a task of the grids given", file=sys.stderr)
        return BAD_INPUT
    with staged_output(args.out, overwrite=args.overwrite, prefix=".sweep-") as staging:
        write_csv(os.path.join(staging, "sweep.csv"), with_reference(rows, reference or {}))
        write_csv(os.path.join(staging, "summary.csv"), table)
        with open(os.path.join(staging, "summary.md"), "w") as f:
            f.write(markdown_table(table))
        figures(staging, sweeps, reference, episode_steps(restored))
    print(markdown_table(table))
    print(f"swept {len(restored)} run(s) in {time.perf_counter() - tic:.1f} s; results in "
          f"{os.path.abspath(args.out)}")  # fmt: skip
    return 0


def audit_reference(
    args: argparse.Namespace, restored: dict[str, tuple], specs: list
) -> audit.Reference | None:
    """The ``--reference-run`` an audit measures regret against (``None`` without one),
    checked to have learned every task of the ``specs`` boxes that a run learned."""
    from robust_options import audit

    reference = restore_reference_run(args, restored, specs)
    if reference is None:
        return None
    built, state, record = reference
    return audit.Reference(built, state, args.reference_run, record["algo"])


def attack(args: argparse.Namespace) -> int:
    """Audits every seed of the runs of ``args`` on each ``--attack`` box (by regret against
    a ``--reference-run``); the exit status.

    Every box is checked around each run's own nominal model, and every run restored
    (saved policies present, the reference's tasks checked), before any search runs.
    """
    from robust_options import audit
    from robust_options.envs.specs import attack_box

    try:
        refuse_existing(args.out, overwrite=args.overwrite)
        restored = restore_runs(args)
        specs = [attack_box(spec) for spec in args.attack]  # after the plugins
        reference = audit_reference(args, restored, specs)
        jobs = [
            (agent, task, dataclasses.replace(b, nominal=built.trainer.uncertainty[task].nominal))
            for agent, (built, _, _) in restored.items()
            for task, b in specs
            if task in built.trainer.tasks
        ]
    except (ValueError, FileNotFoundError, FileExistsError) as err:
        print(f"error: {err}", file=sys.stderr)
        return BAD_INPUT
    if not jobs:
        print("error: no run learned a task of the boxes given", file=sys.stderr)
        return BAD_INPUT
    tic = time.perf_counter()
    results: dict[str, dict[str, audit.TaskAudit]] = {}
    for agent, task, b in jobs:
        built, state, _ = restored[agent]
        results.setdefault(task, {})[agent] = audit.audit_run(
            built, state, task, b, budget=args.budget, search_episodes=args.search_episodes,
            validation_episodes=args.validation_episodes, final_episodes=args.final_episodes,
            fresh_episodes=args.episodes, lanes=args.lanes, devices=args.devices,
            tie_mass=audit.TIE_MASS if args.halve else None, seed=args.seed, reference=reference,
            log=lambda line, at=f"{agent} on {task}": print(f"{at}: {line}", flush=True),
        )  # fmt: skip
    algos = {agent: record["algo"] for agent, (_, _, record) in restored.items()}
    with staged_output(args.out, overwrite=args.overwrite, prefix=".audit-") as staging:
        audit.write(staging, results, algos)
    print(f"audited {len(jobs)} (run, box) pair(s) in {time.perf_counter() - tic:.1f} s; "
          f"results in {os.path.abspath(args.out)}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
