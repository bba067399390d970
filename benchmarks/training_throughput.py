"""Training throughput: env steps per second of whole deep training chunks, per algorithm.

Where ``dqn_update.py`` times the update alone, this times what a run does: acting in
every task (in the model its nature picks), storing, sampling and updating, one jitted
``run_chunk`` of ``--chunk-steps`` env steps per task. The reference is Option-DQN
(``odqn``) in the same run: each algorithm's rate is divided by odqn's of the same
repeat (the chunks are interleaved, so load from other processes hits all), and the
median ratio is reported. Every agent uses the evenly spaced sets over the paper's
ranges (6 models per task) and bounded targets; the alternating schedule counts the
acting task's steps only (each scan step steps one task), so its rate is per task
acting. Compilation and the first chunk (before ``learning_starts``) are excluded.

    python benchmarks/training_throughput.py
    python benchmarks/training_throughput.py --algos odqn static-robust --repeats 9
    python benchmarks/training_throughput.py --smoke
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import numpy as np

from robust_options import qlearning

ALGOS = ("odqn", "dr", "dr-worst", "static-robust", "static-robust-dr", "odqn-alternate")


def config_of(name: str, chunk_steps: int) -> qlearning.DQNConfig:
    """The benchmarked config of ``name`` (``odqn-alternate``: odqn, alternating tasks)."""
    alternate = name.endswith("-alternate")
    return qlearning.DQNConfig(
        algo=name.removesuffix("-alternate"),
        schedule="alternate" if alternate else "lockstep",
        uncertainty_kind="even",
        bounded_targets=True,
        max_steps=100 * chunk_steps,
        chunk_steps=chunk_steps,
        learning_starts=min(1000, chunk_steps),
    )


def env_steps_per_chunk(config: qlearning.DQNConfig) -> int:
    """Env steps a chunk takes, over tasks: one task's per scan step when alternating."""
    tasks = 1 if config.schedule == "alternate" else len(config.tasks)
    return config.chunk_steps * tasks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algos", nargs="+", default=list(ALGOS), help=f"from {ALGOS}")
    parser.add_argument("--chunk-steps", type=int, default=2000, help="env steps per task")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--smoke", action="store_true", help="2 algorithms, tiny chunks")
    args = parser.parse_args()
    if args.smoke:
        args.algos, args.chunk_steps, args.repeats = ["odqn", "dr-worst"], 100, 1
    unknown = sorted(set(args.algos) - set(ALGOS))
    if unknown or args.repeats < 1 or args.chunk_steps < 1:
        raise SystemExit(f"error: --algos from {ALGOS} (unknown {unknown}), --repeats and "
                         "--chunk-steps >= 1")  # fmt: skip
    names = ["odqn", *[a for a in args.algos if a != "odqn"]]
    chunks, states, configs = {}, {}, {}
    for name in names:
        config = configs[name] = config_of(name, args.chunk_steps)
        agent = qlearning.make_dqn(config, config.uncertainty_sets())
        chunks[name] = jax.jit(agent.run_chunk)
        state, _ = jax.block_until_ready(chunks[name](agent.init(jax.random.key(0))))
        states[name] = state  # compiled, and past learning_starts
    rates: dict[str, list[float]] = {n: [] for n in names}
    for _ in range(args.repeats):
        for name in names:
            tic = time.perf_counter()
            states[name], _ = jax.block_until_ready(chunks[name](states[name]))
            rates[name].append(env_steps_per_chunk(configs[name]) / (time.perf_counter() - tic))
    print(f"{'algo':<18} {'env steps/s (median)':>21} {'vs odqn (median ratio)':>23}")
    for name in names:
        ratio = statistics.median(np.array(rates[name]) / np.array(rates["odqn"]))
        print(f"{name:<18} {statistics.median(rates[name]):>21,.0f} {ratio:>23.2f}")
    print(f"({args.repeats} interleaved repeats of one {args.chunk_steps}-step chunk; "
          f"{jax.devices()[0].platform})")  # fmt: skip


if __name__ == "__main__":
    main()
