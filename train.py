"""Train an agent of robust-options, seeds vmapped, into a run directory.

    python train.py                          # the main job: dr-worst, CartPole + Acrobot, 5 seeds
    python train.py --algo odqn --seeds 5 --out runs/odqn
    python train.py --algo rodqn --total-episodes 3000 --max-steps 750000   # the paper's budget
    python train.py --out runs/rodqn --resume                  # continue a killed run, its flags
    python train.py --algo rodqn --help                                      # every flag of an algo

Each algorithm family supplies its config dataclass (the flags are generated from it) and
an ``Algorithm`` (``init`` / ``run_chunk``, the sets, the policies;
``robust_options.algorithm``); ``robust_options.runner`` does the rest (run directory,
checkpoints, resume, progress). See README.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time
from collections.abc import Sequence
from importlib import metadata
from typing import Any

import jax
import numpy as np

from robust_options.devices import request_cpu_devices

# One CPU device per core, asked for before jax starts (importing robust_options.envs
# starts it; where it has started, as in a test, nothing changes): the runner trains a
# group of the seeds on each device, side by side.
request_cpu_devices()

from robust_options import algorithms, envs, runner  # noqa: E402
from robust_options import config as cfg  # noqa: E402
from robust_options.algorithm import Algorithm, Family  # noqa: E402
from robust_options.evaluate import evaluate_grid  # noqa: E402

# The main job, what `python train.py` with no arguments runs: the robust agent that holds
# across the paper's ranges (dr-worst: evenly spaced sets, bounded targets) on both tasks,
# 5 seeds, the config's defaults (150k env steps per task). README.md gives its measured
# wall time, memory and result; `--algo rodqn` is the paper's RO-DQN.
MAIN_JOB = {"algo": "dr-worst", "seeds": 5}


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for package in ("robust-options", "jax", "flax", "optax", "orbax-checkpoint", "gymnasium"):
        try:
            out[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            out[package] = "not installed"
    return out


def saved_record(argv: Sequence[str]) -> dict[str, Any] | None:
    """With ``--resume``: the record (``config.json``) of the run in ``--out``, so that a
    resume needs no flag repeated; ``None`` without ``--resume``. A resume of a directory
    that holds no run is refused (``FileNotFoundError``)."""
    first = argparse.ArgumentParser(add_help=False)
    first.add_argument("--algo", default=MAIN_JOB["algo"])
    first.add_argument("--out", default=None)
    first.add_argument("--resume", action="store_true")
    known, _ = first.parse_known_args(argv)
    if not known.resume:
        return None
    out = known.out or os.path.join("runs", known.algo)
    config_path = os.path.join(out, runner.CONFIG_FILE)
    if not os.path.exists(config_path):
        raise FileNotFoundError(f"cannot resume {out}: {config_path} does not exist")
    return algorithms.read_record(out)


def parse_args(
    argv: Sequence[str] | None, saved: dict[str, Any] | None = None
) -> tuple[argparse.Namespace, Family]:
    """Two passes: ``--algo`` picks the family, whose config fields become flags. A
    ``saved`` record (a resume) supplies the defaults of ``--algo``, ``--seeds`` and
    ``--seed``."""
    defaults = {"algo": MAIN_JOB["algo"], "seeds": MAIN_JOB["seeds"], "seed": 0}
    if saved is not None:
        defaults = {name: saved[name] for name in defaults}
    first = argparse.ArgumentParser(add_help=False)
    first.add_argument("--algo", default=defaults["algo"])
    known, _ = first.parse_known_args(argv)
    if known.algo not in algorithms.algos():
        choices = algorithms.algos()
        print(f"error: unknown --algo {known.algo!r}; choose one of {choices}", file=sys.stderr)
        raise SystemExit(cfg.BAD_INPUT)
    family = algorithms.family_of(known.algo)
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--algo", default=defaults["algo"], choices=algorithms.algos())
    parser.add_argument("--seeds", type=int, default=defaults["seeds"], help="seeds (vmapped)")
    parser.add_argument(
        "--seed", type=int, default=defaults["seed"], help="base seed; seed i uses key i of split"
    )
    parser.add_argument("--out", default=None, help="run directory (default: runs/<algo>)")
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out with its saved flags (a flag given must agree with them)",
    )
    parser.add_argument("--overwrite", action="store_true", help="replace the run in --out")
    parser.add_argument(
        "--eval-episodes", type=int, default=100, help="evaluation episodes per task at the end"
    )
    cfg.add_arguments(parser, family.config_cls, skip=family.fixed)
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds must be >= 1, got {args.seeds}")
    if args.eval_episodes < 0:
        parser.error(f"--eval-episodes must be >= 0, got {args.eval_episodes}")
    if args.resume and args.overwrite:
        parser.error("--resume and --overwrite exclude each other")
    return args, family


def evaluate_nominal(algorithm: Algorithm, state: Any, episodes: int, seed: int) -> dict[str, Any]:
    """Return of every seed's policy on each task's nominal model (common random numbers)."""
    out = {}
    for index, task in enumerate(algorithm.tasks):
        env = envs.make(task)
        nominal = algorithm.sets[task].nominal
        grid = jax.tree.map(lambda x: x[None], nominal)

        def returns(one_seed: Any, env=env, index=index, grid=grid) -> jax.Array:
            policy = algorithm.policy(one_seed, index)
            return evaluate_grid(env, policy, grid, jax.random.key(seed), episodes)[0][0]

        per_seed = np.asarray(jax.jit(jax.vmap(returns))(state))  # (seeds, episodes)
        means = per_seed.mean(axis=1)
        out[task] = {
            "mean_return_per_seed": means.round(3).tolist(),
            "mean": float(means.mean()),
            "std_over_seeds": float(means.std()),
            "episodes": episodes,
        }
    return out


def run_record(args: argparse.Namespace, algorithm: Algorithm) -> dict[str, Any]:
    """What ``config.json`` holds: the algorithm, its config, the seeds, the versions, and
    the plugin files with their hashes (:func:`robust_options.algorithms.plugin_files`)."""
    record = {
        "algo": args.algo,
        "config": dataclasses.asdict(algorithm.config),
        "seed": args.seed,
        "seeds": args.seeds,
        "versions": versions(),
    }
    files = algorithms.plugin_files(getattr(algorithm.config, "plugins", ()))
    return {**record, "plugin_files": files} if files else record


def checked(argv: Sequence[str]) -> tuple[argparse.Namespace, Algorithm, str, dict[str, Any]]:
    """``(args, algorithm, run directory, record)`` of ``argv``, every input checked (the run
    directory too) before anything is announced or written; bad input raises."""
    saved = saved_record(argv)
    args, family = parse_args(argv, saved)
    out = args.out or os.path.join("runs", args.algo)
    overrides = cfg.overrides_from(args, family.config_cls)
    if saved is not None:  # the saved config, under the flags given (the resume compares)
        algorithms.import_run_plugins(saved, out)
        overrides = {**algorithms.from_json(args.algo, saved["config"]), **overrides}
    algorithm = algorithms.make_train(args.algo, overrides)
    record = run_record(args, algorithm)
    runner.check_directory(out, record, resume=args.resume, overwrite=args.overwrite)
    return args, algorithm, out, record


def main(argv: Sequence[str] | None = None) -> int:
    """Trains the run of ``argv``; the exit status (:data:`~robust_options.config.BAD_INPUT`
    for bad input, 1 for a loss that stopped being finite)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv:
        print(f"main job: train.py --algo {MAIN_JOB['algo']} --seeds {MAIN_JOB['seeds']}")
    try:
        args, algorithm, out, record = checked(argv)
    except (FileExistsError, FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return cfg.BAD_INPUT
    files = record.get("plugin_files", [])

    def write_files(directory: str) -> None:
        os.makedirs(os.path.join(directory, "uncertainty"))
        for task, model_set in algorithm.sets.items():
            model_set.save(os.path.join(directory, "uncertainty", f"{task}.json"))
        algorithms.write_plugin_copies(directory, files)

    tic = time.perf_counter()
    print(f"training {args.algo} ({args.seeds} seeds) into {out}", flush=True)
    try:
        state = runner.run(
            algorithm,
            out,
            seed=args.seed,
            num_seeds=args.seeds,
            record=record,
            resume=args.resume,
            overwrite=args.overwrite,
            write_files=write_files,
        )
    except runner.NonFiniteLossError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    except (FileExistsError, FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return cfg.BAD_INPUT
    if args.eval_episodes:
        evaluation = evaluate_nominal(algorithm, state, args.eval_episodes, args.seed)
        with open(os.path.join(out, "evaluation.json"), "w") as f:
            json.dump(evaluation, f, indent=2)
        for task, result in evaluation.items():
            print(
                f"return on nominal {task}: {result['mean']:.1f} ± "
                f"{result['std_over_seeds']:.1f} over {args.seeds} seeds"
            )
    print(f"done in {time.perf_counter() - tic:.0f} s; results in {os.path.abspath(out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
