"""Cost of one online actor-critic step: robust ASAP (5 models) vs ASAP, and their ratio.

A step is what training runs
(:func:`robust_options.linear.actor_critic.make_actor_critic`): draw an action from the
ASAP policy, step CartPole (with auto-reset), compute the TD error (ASAP) or the robust
TD error over the paper's 5 pole lengths (robust ASAP: 5 extra transitions and feature
lookups), and update critic and actor.

Each timing is one jitted ``run_chunk`` (a ``lax.scan`` of ``--steps`` steps, the
training loop itself, no per-step dispatch), for one seed and for ``--seeds`` seeds
vmapped, repeated ``--repeats`` times with the two agents interleaved (so load from
other processes hits both); the median time per step and the median ratio of the
interleaved pairs are reported. Compilation is excluded.

    python benchmarks/linear_step.py
    python benchmarks/linear_step.py --steps 50000 --repeats 9
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from robust_options.envs import sets
from robust_options.linear import actor_critic

AGENTS = ("asap", "robust-asap")


def compiled_chunk(agent: str, steps: int, seeds: int) -> tuple[Callable[[Any], Any], Any]:
    """A jitted ``run_chunk`` over ``seeds`` vmapped seeds, and a state to start it from."""
    config = actor_critic.agent_config(agent, max_steps=steps, chunk_steps=steps)
    algorithm = actor_critic.make_actor_critic(config, sets.paper_set("CartPole", 0))
    state = jax.vmap(lambda i: algorithm.start(jax.random.key(i)))(jnp.arange(seeds))
    chunk = jax.jit(jax.vmap(algorithm.run_chunk))
    jax.block_until_ready(chunk(state))  # compile
    return chunk, state


def seconds(chunk: Callable[[Any], Any], state: Any) -> float:
    start = time.perf_counter()
    jax.block_until_ready(chunk(state))
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=20_000, help="steps per timed chunk")
    parser.add_argument("--seeds", type=int, default=5, help="vmapped seeds of the 2nd row")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--smoke", action="store_true", help="tiny sizes, to check it runs")
    args = parser.parse_args()
    if args.smoke:
        args.steps, args.seeds, args.repeats = 200, 2, 1
    print(f"jax {jax.__version__}, {jax.devices()[0].platform}, {args.steps} steps per chunk")
    print(f"{'seeds':>5} {'agent':>12} {'us/step':>9}   ratio robust/non-robust (median)")
    for seeds in (1, args.seeds):
        compiled = {agent: compiled_chunk(agent, args.steps, seeds) for agent in AGENTS}
        times: dict[str, list[float]] = {agent: [] for agent in AGENTS}
        for _ in range(args.repeats):
            for agent in AGENTS:
                times[agent].append(seconds(*compiled[agent]) / args.steps)
        ratios = [r / n for r, n in zip(times["robust-asap"], times["asap"], strict=True)]
        for agent in AGENTS:
            us = 1e6 * statistics.median(times[agent])
            tail = f"   {statistics.median(ratios):.2f}" if agent == "robust-asap" else ""
            print(f"{seeds:>5} {agent:>12} {us:9.2f}{tail}")


if __name__ == "__main__":
    main()
