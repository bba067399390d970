"""Deep training with one update per env step against one update per two, in two envs.

The reference is the main job's layout (``--num-envs 1 --train-every 1``: one environment
per task, an update after every env step); the subject is ``reproduce.py``'s layout for
the paper's deep agents (``--num-envs 2 --train-every 2``: two environments per task, each
in its own episode, one update per scan step, so half the updates per env step, as
PureJaxRL's DQN does with its many environments). Both run the same algorithm's
jitted chunk of ``--chunk-steps`` env steps per task on 5 seeds split over the CPU devices
(as ``train.py`` runs them), interleaved; the medians of env steps/s over ``--repeats``
and their ratio are printed. Compilation and the first chunk (before
``learning_starts``) are excluded. Returns at the two layouts:
docs/benchmark-details.md#update-interval-the-returns.

    python benchmarks/update_interval.py
    python benchmarks/update_interval.py --algos odqn rodqn --repeats 5
    python benchmarks/update_interval.py --smoke
"""

from __future__ import annotations

import statistics
import time

import jax
from seed_split import chunk_args  # one CPU device per core, before jax starts its backend

from robust_options import qlearning
from robust_options.devices import SeedSplit

ALGOS = ("dqn", "odqn", "rodqn", "dr", "soft-robust")
LAYOUTS = {"1 env, every step": (1, 1), "2 envs, every 2 steps": (2, 2)}


def split_chunk(algo: str, num_envs: int, train_every: int, seeds: int, chunk_steps: int,
                **small) -> tuple:  # fmt: skip
    """``(run, env steps per call)``: ``run()`` trains one chunk of every seed group."""
    config = qlearning.DQNConfig(
        algo=algo, num_envs=num_envs, train_every=train_every, max_steps=100 * chunk_steps,
        chunk_steps=chunk_steps, learning_starts=min(1000, chunk_steps), **small,
    )  # fmt: skip
    dqn = qlearning.make_dqn(config, config.uncertainty_sets())
    init, run_chunk = jax.jit(jax.vmap(dqn.init)), jax.jit(jax.vmap(dqn.run_chunk))
    split = SeedSplit.over(seeds, jax.devices())
    keys = jax.random.split(jax.random.key(0), seeds)
    parts = [run_chunk(init(k))[0] for k in split.split(keys)]  # past learning_starts

    def run() -> None:
        nonlocal parts
        parts = jax.block_until_ready([run_chunk(p)[0] for p in parts])

    run()  # the first chunk that learns: compiled and warm
    return run, seeds * len(config.tasks) * config.chunk_length


def main() -> None:
    args, small = chunk_args(__doc__.split("\n\n")[0], ALGOS)
    names = list(LAYOUTS)
    print(f"{'algo':<12} " + " ".join(f"{n + ', steps/s':>30}" for n in names) + "  ratio")
    for algo in args.algos:
        runs = {n: split_chunk(algo, *LAYOUTS[n], args.seeds, args.chunk_steps, **small)
                for n in names}  # fmt: skip
        rates: dict[str, list[float]] = {n: [] for n in names}
        for _ in range(args.repeats):
            for name, (run, steps) in runs.items():
                tic = time.perf_counter()
                run()
                rates[name].append(steps / (time.perf_counter() - tic))
        medians = [statistics.median(rates[n]) for n in names]
        cells = " ".join(f"{m:>30,.0f}" for m in medians)
        print(f"{algo:<12} {cells}  {medians[1] / medians[0]:.2f}x", flush=True)


if __name__ == "__main__":
    main()
