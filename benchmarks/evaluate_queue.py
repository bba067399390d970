"""The work-queue evaluation (``evaluate_grid(..., lanes=L)``) against the vmapped loop.

``evaluate_grid`` steps every episode of a batch side by side in one vmapped
``while_loop``, which runs until the batch's longest episode ends. With ``lanes=L`` the
same episodes (the same initial states and keys) run as a work queue: ``L`` lanes, each
starting the next episode when its own ends. Measured on the audit's batch shape: every
seed of a saved run, 32 models drawn uniformly from ``benchmarks/audit.py``'s 4-D box of
the task, 32 episodes each; per lane count (last: 256 lanes split over every device, one
per core; the others run on one of those devices, slower than on a lone device, which
``--devices 1`` gives them), the median of ``--repeats`` warm calls (compiled first), its
ratio to the vmapped loop (``lanes=None``, the reference, in the same run), the mean episode length
and the longest, and the fraction of episodes whose return differs from the reference's.
Returns are not bit-equal in general: a batch laid out differently may round a Q-value
differently, which flips a near-tie between actions, and in chaotic dynamics (Acrobot) a
rounding difference grows into another trajectory.

    python benchmarks/evaluate_queue.py runs/dr-worst runs/static-robust-dr
    python benchmarks/evaluate_queue.py --smoke      # a fresh network, 2 repeats: it runs
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
import audit as audit_benchmark  # first: it asks for --devices CPU devices (one per core)

from robust_options import algorithms, audit, envs
from robust_options.evaluate import evaluate_grid, replicated

LANES = (None, 512, 256, 128, 64)  # on one device; then 256 split over every device


def batch_fn(algorithm: Any, task: str, box: Any, episodes: int, lanes: int | None,
             devices: int = 1) -> Any:  # fmt: skip
    """``f(state, values, key) -> (returns, lengths)``, every seed's, jitted."""
    index, env = algorithm.tasks.index(task), envs.make(task)

    def one_seed(seed_state: Any, values: jax.Array, key: jax.Array) -> Any:
        policy = algorithm.policy(seed_state, index)
        params = box.params_at(values)
        return evaluate_grid(env, policy, params, key, episodes, lanes=lanes, devices=devices)

    f = jax.jit(jax.vmap(one_seed, in_axes=(0, 0, None)))
    if devices == 1:
        return f
    return lambda *args: f(*jax.device_put(args, replicated(devices)))


def measure(algorithm: Any, state: Any, task: str, args: Any) -> None:
    task, box = audit_benchmark.box_of(audit_benchmark.BOXES[task], algorithm)
    seeds = jax.tree.leaves(state)[0].shape[0]
    unit = jax.random.uniform(jax.random.key(7), (seeds, args.models, box.dims))
    values = jnp.asarray(box.values_at_unit(np.asarray(unit)))
    key = audit.audit_keys(0).search
    reference, reference_s = None, None
    print(f"{task}: {seeds} seeds x {args.models} models x {args.episodes} episodes")
    print("  lanes per seed | warm call, median | vs the vmapped loop | mean length, longest | "
          "returns differing")  # fmt: skip
    layouts = [(lanes, 1) for lanes in LANES]
    layouts += [(256, jax.device_count())] if jax.device_count() > 1 else []
    for lanes, devices in layouts:
        f = batch_fn(algorithm, task, box, args.episodes, lanes, devices)
        out = jax.block_until_ready(f(state, values, key))
        times = []
        for _ in range(args.repeats):
            tic = time.perf_counter()
            out = jax.block_until_ready(f(state, values, key))
            times.append(time.perf_counter() - tic)
        median = statistics.median(times)
        returns, lengths = (np.asarray(x) for x in out)
        if reference is None:
            reference, reference_s = returns, median
        differ = float(np.mean(returns != reference))
        where = f" over {devices} devices" if devices > 1 else ""
        print(f"  {lanes or 'all (the vmapped loop)'}{where} | {median:.3f} s | "
              f"{reference_s / median:.2f}x | {lengths.mean():.0f}, {lengths.max()} | "
              f"{differ:.2%}", flush=True)  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("runs", nargs="*", help="run directories written by train.py")
    parser.add_argument("--models", type=int, default=32, help="models per seed")
    parser.add_argument("--episodes", type=int, default=audit.SEARCH_EPISODES)
    parser.add_argument("--repeats", type=int, default=5, help="warm calls per lane count")
    parser.add_argument(
        "--devices", type=int, default=None,
        help="CPU devices this process asks for, read before jax starts (default: one per "
        "core; 1: every layout on a lone device, with no split row)",
    )  # fmt: skip
    parser.add_argument("--smoke", action="store_true", help="a fresh network, tiny batches")
    args = parser.parse_args(argv)
    if args.devices is not None and args.devices != jax.device_count():
        parser.error(f"--devices {args.devices}: jax has {jax.device_count()} devices")
    for name in ("models", "episodes", "repeats"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    if args.smoke:
        algorithm = algorithms.make_train("dqn", audit_benchmark.SMOKE_CONFIG)
        state = jax.jit(jax.vmap(algorithm.start))(jax.random.split(jax.random.key(0), 2))
        loaded = [("--smoke", algorithm, state)]
        args.models, args.episodes, args.repeats = 8, 4, 2
    elif not args.runs:
        parser.error("give run directories (or --smoke)")
    else:
        loaded = [(run, *algorithms.restore(run)[:2]) for run in args.runs]
    print(f"jax {jax.__version__}, {jax.devices()[0].platform}; {audit_benchmark.load()}")
    for run, algorithm, state in loaded:
        print(f"{run}: {algorithm.tasks}", flush=True)
        for task in algorithm.tasks:
            measure(algorithm, state, task, args)
    print(f"({audit_benchmark.load()})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
