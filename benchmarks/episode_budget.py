"""One chunk of deep training with and without an episode budget (5 seeds vmapped).

With ``--total-episodes`` (the paper's budget) each seed stops acting once its tasks
have spent their episodes, so the step has a per-seed "still alive" predicate. It used
to gate the whole step with a ``lax.cond``; under ``vmap`` that cond got the replay
buffers as operands, one branch writing them and one not, and XLA copied them every
step: 2.5x slower than the same run without a budget. The step now masks instead. This
times ``run_chunk`` for both configs, interleaved, and prints the ratio (about 1.0 when
the budget costs nothing). The budget is never reached within the timed chunks, so both
do the same work.

    python benchmarks/episode_budget.py [--algo odqn] [--chunk-steps 2000] [--repeats 3]
    python benchmarks/episode_budget.py --smoke      # tiny chunks and network, to check it runs
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from robust_options import qlearning


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algo", default="odqn", choices=sorted(qlearning.Q_ALGORITHMS))
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--chunk-steps", type=int, default=2000, help="env steps per chunk")
    parser.add_argument("--repeats", type=int, default=3, help="timed chunks per config")
    parser.add_argument("--smoke", action="store_true", help="tiny sizes: check that it runs")
    args = parser.parse_args()
    small = {}
    if args.smoke:
        args.seeds, args.chunk_steps, args.repeats = 2, 100, 1
        small = {"hidden_size": 16, "buffer_size": 200, "batch_size": 8, "learning_starts": 50}
    steps = args.chunk_steps * (args.repeats + 1)
    base = {"algo": args.algo, "chunk_steps": args.chunk_steps, "max_steps": steps, **small}
    budgets = {"no budget": None, "3000 episodes": 3000}
    keys = jax.random.split(jax.random.key(0), args.seeds)
    chunks, states = {}, {}
    for name, total in budgets.items():
        config = qlearning.DQNConfig(total_episodes=total, **base)
        agent = qlearning.make_dqn(config, config.uncertainty_sets())
        chunks[name] = jax.jit(jax.vmap(agent.run_chunk))
        states[name], _ = jax.block_until_ready(chunks[name](jax.vmap(agent.init)(keys)))
    times: dict[str, list[float]] = {name: [] for name in budgets}
    for _ in range(args.repeats):
        for name, run_chunk in chunks.items():
            start = time.perf_counter()
            states[name], _ = jax.block_until_ready(run_chunk(states[name]))
            times[name].append(time.perf_counter() - start)
    medians = {name: float(np.median(t)) for name, t in times.items()}
    for name, median in medians.items():
        rate = args.seeds * args.chunk_steps / median
        print(f"{name:14s} median {median:7.3f} s per chunk ({rate:8.0f} env steps/s per task)")
    print(f"budget / no budget: {medians['3000 episodes'] / medians['no budget']:.2f}x")


if __name__ == "__main__":
    main()
