"""Vectorised hyperparameter search of any agent, ranked by a robust objective.

    python hparam_search.py --algo rodqn --max-steps 50000 --chunk-steps 5000 \\
        --space learning_rate=log:1e-4:1e-3 exploration_steps=5000,10000,20000 \\
        --num-configs 8 --seeds 2 --out searches/rodqn
    python hparam_search.py --algo deep-ropi --tasks Pendulum --max-steps 100000 \\
        --space learning_rate=log:1e-4:1e-3 ent_coef=0,0.01 --out searches/deep-ropi
    python hparam_search.py --algo ppo --help                   # the flags of a family
    python hparam_search.py --space-file space.toml --method grid --max-configs-per-call 4
    python hparam_search.py --out searches/rodqn --resume ...   # same flags: finish a killed search
    python train.py $(cat searches/rodqn/best_config.args)      # train the winner

The space: ``field=v1,v2,...`` (a list), ``field=log:low:high`` or ``field=linear:low:high``
(continuous; random search), ``...:low:high:n`` (n points); a ``--space-file`` holds the
same as a JSON or TOML table (``learning_rate = "log:1e-4:1e-3"``, ``gamma = [0.98, 0.99]``).
``--algo`` is any of train.py's, and its family's config gives the flags. Only the
config's traced fields (declared ``traced=True``; a bad ``--space`` lists them) can be
searched; every other flag of the
config sets the base config all candidates share (``--plugins MODULE_OR_FILE`` as
train.py's), and the base config itself is always candidate 0. Each config x seed
trains, then its greedy policy is evaluated on each task's evaluation grid (``--grid``,
as ``eval_sweep.py``; default the paper's grids) with ``--episodes`` episodes per
setting; the objective is the mean over tasks of the grid mean return scaled to [0, 1]
(``worst_score``: the same of the worst setting).

Writes into ``--out``: ``config.json`` (the search), ``chunks/*.npz`` (every finished call;
``--resume`` skips them), ``results.csv`` and ``results.md`` (ranked), ``best_config.json``
(its config) and ``best_config.args`` (its ``train.py`` flags).

Devices: the config x seed axis is sharded over every device JAX sees (``--devices N``:
the first N); on CPU, ``XLA_FLAGS=--xla_force_host_platform_device_count=4`` makes four.
Several hosts: start the same command on each with ``--distributed``, which calls
``jax.distributed.initialize()`` (coordinator and process ids from the cluster's
environment, e.g. SLURM, or ``JAX_COORDINATOR_ADDRESS`` / ``JAX_NUM_PROCESSES`` /
``JAX_PROCESS_ID``); ``--out`` must be on a shared filesystem, and process 0 writes.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

from robust_options import algorithms, search, sweep
from robust_options import config as cfg
from robust_options.algorithm import Family

DEFAULT_ALGO = "rodqn"


def family_of(argv: Sequence[str] | None) -> Family:
    """The family of the ``--algo`` in ``argv`` (its config class gives the flags); an
    unknown name gets the default's, and the full parse refuses it."""
    first = argparse.ArgumentParser(add_help=False)
    first.add_argument("--algo", default=DEFAULT_ALGO)
    known, _ = first.parse_known_args(argv)
    known_algo = known.algo if known.algo in algorithms.algos() else DEFAULT_ALGO
    return algorithms.family_of(known_algo)


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    """Two passes, as ``train.py``'s: ``--algo`` picks the family, whose config's fields
    become flags."""
    family = family_of(argv)
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--algo", default=DEFAULT_ALGO, choices=algorithms.algos())
    parser.add_argument("--space", nargs="+", default=[], help="field=spec ... (see above)")
    parser.add_argument("--space-file", default=None, help="JSON or TOML table of field = spec")
    parser.add_argument("--method", choices=("random", "grid"), default="random")
    parser.add_argument("--num-configs", type=int, default=8, help="random draws (random only)")
    parser.add_argument("--search-seed", type=int, default=0, help="seed of the random draws")
    parser.add_argument("--seeds", type=int, default=2, help="training seeds per config")
    parser.add_argument("--seed", type=int, default=0, help="base training seed (as train.py)")
    parser.add_argument(
        "--grid",
        action="append",
        default=None,
        help="TASK:field=lo:hi:n[,field=v1/v2/...] (repeatable; default: the paper's grids)",
    )
    parser.add_argument("--episodes", type=int, default=20, help="episodes per grid setting")
    parser.add_argument("--eval-seed", type=int, default=0, help="key of the evaluation (CRN)")
    parser.add_argument(
        "--max-configs-per-call", type=int, default=8, help="configs per compiled call (x seeds)"
    )
    parser.add_argument("--devices", type=int, default=0, help="devices to shard over (0: all)")
    parser.add_argument(
        "--distributed", action="store_true", help="call jax.distributed.initialize() first"
    )
    parser.add_argument("--out", default=None, help="output directory (default: searches/<algo>)")
    parser.add_argument("--resume", action="store_true", help="finish the search in --out")
    parser.add_argument("--overwrite", action="store_true", help="replace the search in --out")
    cfg.add_arguments(parser, family.config_cls, skip=family.fixed)
    args = parser.parse_args(argv)
    for name in ("num_configs", "seeds", "episodes", "max_configs_per_call"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.devices < 0:
        parser.error(f"--devices must be >= 0, got {args.devices}")
    if args.resume and args.overwrite:
        parser.error("--resume and --overwrite exclude each other")
    if not args.space and args.space_file is None:
        parser.error("give the search space with --space and/or --space-file")
    return args


def build(args: argparse.Namespace) -> search.Search:
    """The search the flags describe; a bad space, config or grid raises ValueError."""
    config_cls = algorithms.family_of(args.algo).config_cls
    base = algorithms.configure(args.algo, cfg.overrides_from(args, config_cls))
    tasks = algorithms.family_of(args.algo).make_train(base).tasks
    space = search.load_space(args.space_file, config_cls) if args.space_file else {}
    for name, dim in search.parse_space(args.space, config_cls).items():
        if name in space:
            raise ValueError(f"search space: field {name!r} is in both --space and --space-file")
        space[name] = dim
    grids = {t: sweep.paper_grid(t) for t in tasks}
    for spec in args.grid or []:
        task, axes = sweep.parse_grid(spec)
        if task not in tasks:
            raise ValueError(f"--grid {spec!r}: the agent learns {list(tasks)}, not {task!r}")
        grids[task] = axes
    evaluation = search.Evaluation(grids, args.episodes, args.eval_seed)
    return search.Search(
        args.algo,
        base,
        space,
        args.method,
        args.num_configs,
        args.search_seed,
        args.seeds,
        args.seed,
        evaluation,
    )


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    import jax

    if args.distributed:
        jax.distributed.initialize()
    devices = jax.devices()[: args.devices or None]
    out = args.out or f"searches/{args.algo}"
    tic = time.perf_counter()
    try:
        spec = build(args)
        rows = search.run_search(
            spec,
            out,
            max_configs_per_call=args.max_configs_per_call,
            resume=args.resume,
            overwrite=args.overwrite,
            devices=devices,
            log=lambda line: print(line, flush=True),
        )
    except (FileExistsError, FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return cfg.BAD_INPUT
    if jax.process_index() == 0:
        with open(f"{out}/{search.RESULTS_MD}") as f:
            print(f.read())
        best = rows[0]
        print(f"best: config {best['config']} (objective {best['objective']:.3f}); "
              f"train it with: python train.py $(cat {out}/{search.BEST_ARGS})")  # fmt: skip
        print(f"done in {time.perf_counter() - tic:.0f} s; results in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
