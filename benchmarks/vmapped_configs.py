"""N configs in one vmapped call vs N sequential ``train`` calls (compile time counted).

The configs differ only in traced hyperparameters (learning rate, epsilon schedule,
gamma; ``robust_options.qlearning.TRACED``). Four ways to train all N, one seed each:

- ``sequential``: what one would do without traced hyperparameters: for each config,
  ``jax.jit(make_train(config).train)(key)``, a fresh compilation per config;
- ``sequential-shared``: one ``jax.jit(algorithm.train)`` compiled once and called N times
  with each config's :class:`~robust_options.qlearning.Hyperparams`;
- ``vmapped``: ``jax.jit(jax.vmap(algorithm.train, axis_name=...))`` over the N configs, one
  call, the agent's conds sharing their predicates over the configs (``DQN.shared``, as
  ``hparam_search.py`` runs);
- ``vmapped-plain``: the same without the shared predicates (every ``lax.cond`` becomes a
  ``select`` that runs both branches and copies the state, replay buffer included).

Each timing is wall time from nothing compiled to every result on the host
(``jax.clear_caches()`` before each; compiled ahead of time, so the compile share is
shown), repeated ``--repeats`` times with the four interleaved; medians and the median
ratios of the interleaved repeats are printed.

    python benchmarks/vmapped_configs.py
    python benchmarks/vmapped_configs.py --configs 8 --max-steps 2000 --algo odqn --repeats 3
    python benchmarks/vmapped_configs.py --smoke      # 2 tiny dqn configs, once: check it runs
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from robust_options import qlearning
from robust_options.algorithm import Algorithm
from robust_options.config import hyperparams_of
from robust_options.qlearning import family


def configs_of(args: argparse.Namespace) -> list[qlearning.DQNConfig]:
    """N configs spread over learning rate, exploration length and gamma."""
    base = qlearning.DQNConfig(
        algo=args.algo,
        total_episodes=None,
        max_steps=args.max_steps,
        chunk_steps=args.max_steps // 2,
        learning_starts=args.max_steps // 4,  # updates from a quarter of the run on
        hidden_size=args.hidden_size,
    )
    rates = np.geomspace(1e-4, 1e-3, args.configs)
    return [
        dataclasses.replace(
            base,
            learning_rate=float(lr),
            exploration_steps=500 * (1 + i % 4),
            gamma=(0.98, 0.99)[i % 2],
        )
        for i, lr in enumerate(rates)
    ]


def compile_then_run(fn: Callable, *args: Any) -> tuple[float, Callable]:
    """Compiles ``fn`` for ``args`` (ahead of time) and runs it; the compile seconds and
    the compiled function."""
    tic = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    seconds = time.perf_counter() - tic
    jax.device_get(compiled(*args)[0].params)
    return seconds, compiled


def agent_of(config: qlearning.DQNConfig, axis_name: str | None = None) -> Algorithm:
    """The agent of ``config`` against its own (the paper's) uncertainty sets."""
    return family.make_train(config, axis_name)


def sequential(configs: list[qlearning.DQNConfig], key: jax.Array) -> float:
    return sum(compile_then_run(agent_of(c).train, key)[0] for c in configs)


def sequential_shared(configs: list[qlearning.DQNConfig], key: jax.Array) -> float:
    seconds, train = compile_then_run(agent_of(configs[0]).train, key, hyperparams_of(configs[0]))
    for c in configs[1:]:  # the same compiled function (a fresh jit would compile again)
        jax.device_get(train(key, hyperparams_of(c))[0].params)
    return seconds


def vmapped(
    configs: list[qlearning.DQNConfig], key: jax.Array, axis_name: str | None = "runs"
) -> float:
    algorithm = agent_of(configs[0], axis_name)
    keys = jnp.stack([key] * len(configs))  # the same seed as the sequential runs
    train = jax.vmap(algorithm.train, axis_name=axis_name)
    return compile_then_run(train, keys, algorithm.stack(configs))[0]


def vmapped_plain(configs: list[qlearning.DQNConfig], key: jax.Array) -> float:
    return vmapped(configs, key, axis_name=None)


def timed(fn: Callable, *args: Any) -> tuple[float, float]:
    """Wall seconds of ``fn(*args)`` from an empty compilation cache, and its compile part."""
    jax.clear_caches()
    tic = time.perf_counter()
    compile_seconds = fn(*args)
    return time.perf_counter() - tic, compile_seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--algo", default="rodqn", choices=sorted(qlearning.Q_ALGORITHMS))
    parser.add_argument("--configs", type=int, default=8)
    parser.add_argument("--max-steps", type=int, default=2000, help="env steps per task")
    parser.add_argument("--hidden-size", type=int, default=128)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--smoke", action="store_true", help="tiny sizes: check that it runs")
    args = parser.parse_args()
    if args.smoke:
        args.algo, args.configs, args.max_steps, args.repeats = "dqn", 2, 200, 1
        args.hidden_size = 16
    configs = configs_of(args)
    key = jax.random.key(0)
    ways = {
        "sequential": sequential,
        "sequential-shared": sequential_shared,
        "vmapped": vmapped,
        "vmapped-plain": vmapped_plain,
    }
    times: dict[str, list[float]] = {w: [] for w in ways}
    compiles: dict[str, list[float]] = {w: [] for w in ways}
    for _ in range(args.repeats):
        for name, fn in ways.items():
            total, compile_seconds = timed(fn, configs, key)
            times[name].append(total)
            compiles[name].append(compile_seconds)
    print(
        f"{args.configs} configs of {args.algo}, CartPole + Acrobot, {args.max_steps} env steps "
        f"per task, hidden {args.hidden_size}, {args.repeats} repeats, device "
        f"{jax.devices()[0].platform} x{jax.device_count()}"
    )
    for name, values in times.items():
        print(f"{name:>18}: median {statistics.median(values):6.1f} s, of which compile "
              f"{statistics.median(compiles[name]):5.1f} s  (all: "
              f"{', '.join(f'{v:.1f}' for v in values)})")  # fmt: skip
    for name in ("sequential", "sequential-shared", "vmapped-plain"):
        ratios = [s / v for s, v in zip(times[name], times["vmapped"], strict=True)]
        print(f"{name} / vmapped: median ratio {statistics.median(ratios):.2f}")


if __name__ == "__main__":
    main()
