"""Seeds split over CPU devices: a deep training chunk of 5 seeds on one device vs two.

The reference is the runner's old layout, every seed in one ``vmap`` on one device; the
subject is :class:`robust_options.devices.SeedSplit` over the CPU devices (seeds 0-2 on
one, 3-4 on the other), dispatched together as ``runner.run`` does. Both run the same
jitted chunk (each algorithm's main-job config, ``--chunk-steps`` env steps per task) on
the same states, interleaved; the median over ``--repeats`` and the ratio are printed, and
whether the two layouts' states agree bit for bit after the last repeat. Compilation and
the first chunk (before ``learning_starts``) are excluded.

    python benchmarks/seed_split.py
    python benchmarks/seed_split.py --algos dr-worst --repeats 5
    python benchmarks/seed_split.py --smoke
"""

from __future__ import annotations

import argparse
import statistics
import time

from robust_options.devices import SeedSplit, request_cpu_devices

request_cpu_devices()  # before jax starts: one CPU device per core

import jax  # noqa: E402
import numpy as np  # noqa: E402

from robust_options import qlearning  # noqa: E402

ALGOS = ("odqn", "dr-worst", "static-robust-worst")


def timed(fn) -> float:
    """Seconds of ``fn()`` (it blocks until its results are ready)."""
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


# --smoke: a network and buffers small enough to compile in a second or two.
SMOKE = dict(tasks=("CartPole",), hidden_size=16, buffer_size=200, batch_size=8, num_models=2)


def compare(algo: str, seeds: int, chunk_steps: int, repeats: int, **small) -> dict:
    """One algorithm's chunk on one device and split over every device, interleaved."""
    config = qlearning.DQNConfig(
        algo=algo, max_steps=100 * chunk_steps, chunk_steps=chunk_steps,
        learning_starts=min(1000, chunk_steps), **small,
    )  # fmt: skip
    dqn = qlearning.make_dqn(config, config.uncertainty_sets())
    init, run_chunk = jax.jit(jax.vmap(dqn.init)), jax.jit(jax.vmap(dqn.run_chunk))
    keys = jax.random.split(jax.random.key(0), seeds)
    split = SeedSplit.over(seeds, jax.devices())
    one = run_chunk(init(keys))[0]  # past learning_starts: every chunk after learns
    parts = [run_chunk(init(k))[0] for k in split.split(keys)]
    times: dict[str, list[float]] = {"one device": [], "split": []}
    for _ in range(repeats):

        def alone() -> None:
            nonlocal one
            one = jax.block_until_ready(run_chunk(one)[0])

        def side_by_side() -> None:
            nonlocal parts
            parts = jax.block_until_ready([run_chunk(p)[0] for p in parts])

        times["one device"].append(timed(alone))
        times["split"].append(timed(side_by_side))
    same = jax.tree.map(
        lambda a, b: np.array_equal(np.asarray(a), np.asarray(b)), one, split.gather(parts)
    )
    medians = {k: statistics.median(v) for k, v in times.items()}
    return {
        "algo": algo,
        "groups": [g.stop - g.start for g in split.groups],
        **medians,
        "speed-up": medians["one device"] / medians["split"],
        "bit for bit": all(jax.tree.leaves(same)),
    }


def chunk_args(description: str, algos: tuple[str, ...]) -> tuple[argparse.Namespace, dict]:
    """The flags of a benchmark of 5-seed training chunks, and the config fields of its
    agent (``--smoke``: a small one, odqn, 4 seeds, tiny chunks); prints what it runs."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument(
        "--algos", nargs="+", default=list(algos), choices=list(qlearning.Q_ALGORITHMS)
    )
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--chunk-steps", type=int, default=2000, help="env steps per task")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--smoke", action="store_true", help="a small agent, 4 seeds, tiny chunks")
    args = parser.parse_args()
    if args.smoke:
        args.algos, args.chunk_steps, args.repeats, args.seeds = ["odqn"], 100, 1, 4
    print(f"jax {jax.__version__}, {jax.device_count()} {jax.default_backend()} devices, "
          f"{args.seeds} seeds, chunks of {args.chunk_steps} env steps per task")  # fmt: skip
    return args, SMOKE if args.smoke else {}


def main() -> None:
    args, small = chunk_args(__doc__.split("\n\n")[0], ALGOS)
    print(f"{'algo':<20} {'groups':<8} {'one device s':>12} {'split s':>8} "
          f"{'speed-up':>8}  bit for bit")  # fmt: skip
    for algo in args.algos:
        r = compare(algo, args.seeds, args.chunk_steps, args.repeats, **small)
        groups = "+".join(map(str, r["groups"]))
        print(f"{r['algo']:<20} {groups:<8} {r['one device']:>12.2f} {r['split']:>8.2f} "
              f"{r['speed-up']:>7.2f}x  {r['bit for bit']}", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
