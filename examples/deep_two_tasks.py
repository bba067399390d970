"""The paper's deep experiment on the nominal models: DQN, Option-DQN and RO-DQN.

Trains each algorithm on CartPole (200 steps) and Acrobot (2 torques, 500 steps) at
once, several seeds in one ``vmap``, then evaluates the final greedy policy of each
task's head on the task's nominal model (pole half-length 0.5 m, link-1 mass 1 kg),
``--episodes`` episodes per seed, and prints the mean return per seed and the mean and
standard deviation over seeds. The paper's claim on the nominal models: Option-DQN and
RO-DQN solve both tasks (here: >= 195 on CartPole, >= -100 on Acrobot), while the
single-head DQN struggles to solve both with one shared head.

    python examples/deep_two_tasks.py                       # dqn, odqn, rodqn; 3 seeds
    python examples/deep_two_tasks.py --algos rodqn --seeds 5 --max-steps 100000
    python examples/deep_two_tasks.py --set learning_rate=1e-3 train_every=2
    python examples/deep_two_tasks.py --out results/deep_two_tasks.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from robust_options import dqn
from robust_options.evaluate import evaluate_grid

TARGETS = {"CartPole": 195.0, "Acrobot": -100.0}


def nominal_returns(
    trainer: dqn.DQN, runners: dqn.RunnerState, key: jax.Array, episodes: int
) -> np.ndarray:
    """Mean greedy return ``(seeds, tasks)`` of every seed's final policy, nominal models."""

    def one_seed(runner: dqn.RunnerState, key: jax.Array) -> jax.Array:
        means = []
        for k, env in enumerate(trainer.envs):
            grid = jax.tree.map(lambda x: x[None], trainer.nominal(k))
            returns, _ = evaluate_grid(env, trainer.greedy_policy(runner, k), grid, key, episodes)
            means.append(returns.mean())
        return jnp.stack(means)

    seeds = jax.tree.leaves(runners)[0].shape[0]
    return np.asarray(jax.jit(jax.vmap(one_seed))(runners, jax.random.split(key, seeds)))


def run(config: dqn.DQNConfig, seeds: int, seed: int, episodes: int) -> dict:
    """Trains ``seeds`` seeds of ``config`` and evaluates them; a JSON-ready summary."""
    trainer = dqn.make_train(config)
    keys = jax.random.split(jax.random.key(seed), seeds)
    start = time.perf_counter()
    runners, metrics = jax.block_until_ready(jax.jit(jax.vmap(trainer.train))(keys))
    train_seconds = time.perf_counter() - start
    returns = nominal_returns(trainer, runners, jax.random.key(seed + 1), episodes)
    return {
        "algo": config.algo,
        "train_seconds": train_seconds,
        "env_steps": np.asarray(runners.env_steps).tolist(),
        "episodes": np.asarray(runners.episodes).tolist(),
        "nonfinite_loss": bool(np.any(metrics["nonfinite_loss"])),
        "returns": {t: returns[:, k].tolist() for k, t in enumerate(config.tasks)},
    }


def parse_override(item: str) -> tuple[str, object]:
    """``"learning_rate=1e-3"`` -> ``("learning_rate", 0.001)``, typed like the default."""
    name, _, text = item.partition("=")
    fields = {f.name: f for f in dataclasses.fields(dqn.DQNConfig)}
    if name not in fields:
        raise SystemExit(f"--set: DQNConfig has no field {name!r}; fields are {sorted(fields)}")
    default = fields[name].default
    return name, (text.lower() == "true") if isinstance(default, bool) else type(default)(text)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algos", nargs="+", default=["dqn", "odqn", "rodqn"])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0, help="base seed")
    parser.add_argument("--max-steps", type=int, default=50_000, help="env steps per task")
    parser.add_argument("--total-episodes", type=int, default=0, help="0: no episode budget")
    parser.add_argument("--episodes", type=int, default=100, help="evaluation episodes")
    parser.add_argument(
        "--set", nargs="*", default=[], metavar="FIELD=VALUE", help="other DQNConfig fields"
    )
    parser.add_argument("--out", help="write the summary as JSON here")
    args = parser.parse_args()
    overrides = dict(parse_override(item) for item in args.set)
    results = []
    for algo in args.algos:
        config = dqn.DQNConfig(
            algo=algo,
            max_steps=args.max_steps,
            chunk_steps=args.max_steps // 10,
            total_episodes=args.total_episodes or None,
            **overrides,
        )
        result = run(config, args.seeds, args.seed, args.episodes)
        result["config"] = dataclasses.asdict(config)
        results.append(result)
        cells = []
        for task, values in result["returns"].items():
            v = np.asarray(values)
            ok = "ok" if v.mean() >= TARGETS[task] else "below target"
            cells.append(f"{task} {v.mean():7.1f} +- {v.std():5.1f} {np.round(v, 1).tolist()} {ok}")
        print(f"{algo:>11} ({result['train_seconds']:.0f} s): " + " | ".join(cells), flush=True)
    if args.out:
        with open(args.out, "x") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
