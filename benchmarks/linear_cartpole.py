"""The paper's linear CartPole experiment (section "Linear ROPI: ASAP", Figure 2a), end to end.

Trains the three online agents (misspecified, ASAP, robust ASAP; ``--seeds`` seeds each,
vmapped in one compiled call per agent) on the nominal pole half-length 0.5 m, then
evaluates every learned policy (its own sampling, as trained) for ``--episodes``
episodes at each of ``--lengths`` pole half-lengths evenly spaced over 0.5-5.0 m, with
common random numbers across agents. A seed *solves* a length when its mean return
there is at least 195 of 200. The paper: the misspecified agent fails at every length;
ASAP and robust ASAP solve the whole range.

    python benchmarks/linear_cartpole.py                       # the table in BENCHMARKS.md
    python benchmarks/linear_cartpole.py --grid                # the step-size grid
    python benchmarks/linear_cartpole.py --ropi                # batch ROPI too (Algorithm 1)
    python benchmarks/linear_cartpole.py --plot partition.png  # Figure 1b: learned partitions

Training times include compilation; ``--out FILE`` writes every number as JSON.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from robust_options import envs
from robust_options.algorithm import Algorithm
from robust_options.envs import sets
from robust_options.evaluate import evaluate_grid
from robust_options.linear import actor_critic, ropi
from robust_options.linear.figures import partition_plot

SOLVED = 195.0
ACTOR_LRS = (0.02, 0.05, 0.1, 0.2, 0.5)
CRITIC_LRS = (0.05, 0.1, 0.2, 0.5)


def evaluate(env: Any, algorithm: Algorithm, states: Any, grid: Any, episodes: int) -> np.ndarray:
    """Mean return per (seed, length); seed ``i`` is evaluated with key ``10_000 + i``."""
    seeds = jax.tree.leaves(states)[0].shape[0]
    keys = jax.vmap(jax.random.key)(10_000 + jnp.arange(seeds))

    def one(state: Any, key: jax.Array) -> jax.Array:
        returns, _ = evaluate_grid(env, algorithm.policy(state, 0), grid, key, episodes)
        return returns.mean(-1)

    return np.asarray(jax.jit(jax.vmap(one))(states, keys))


def train_seeds(algorithm: Algorithm, seeds: int) -> tuple[Any, dict[str, np.ndarray], float]:
    """``train(key(i))`` for seeds ``i = 0 .. seeds - 1`` in one vmapped call, and its time."""
    start = time.perf_counter()
    states, metrics = jax.jit(jax.vmap(lambda i: algorithm.train(jax.random.key(i))))(
        jnp.arange(seeds)
    )
    jax.block_until_ready(states)
    return states, jax.tree.map(np.asarray, metrics), time.perf_counter() - start


def report(name: str, lengths: np.ndarray, means: np.ndarray, seconds: float) -> dict[str, Any]:
    solved = (means >= SOLVED).all(axis=1)
    print(f"\n{name}: {means.shape[0]} seeds trained in {seconds:.1f} s (compilation included)")
    print("  half-length [m] " + " ".join(f"{x:6.2f}" for x in lengths))
    print("  mean over seeds " + " ".join(f"{x:6.1f}" for x in means.mean(0)))
    print("  worst seed      " + " ".join(f"{x:6.1f}" for x in means.min(0)))
    print(
        f"  seeds solving every length: {int(solved.sum())}/{len(solved)}; "
        f"lengths solved by every seed: {int((means >= SOLVED).all(0).sum())}/{len(lengths)}"
    )
    return {
        "train_seconds": seconds,
        "mean_return": means.tolist(),
        "seeds_solving_all": int(solved.sum()),
    }


def step_size_grid(
    env: Any, grid: Any, model_set: sets.UncertaintySet, args: argparse.Namespace
) -> dict[str, Any]:
    """Every (actor_lr, critic_lr) pair for ASAP and robust ASAP, vmapped over pairs and seeds.

    The step sizes live in the runner state (its ``hyperparams``), so the whole grid is one
    compiled call per agent: ``init`` with the pair's step sizes, run every chunk, evaluate.
    """
    pairs = np.array(list(itertools.product(ACTOR_LRS, CRITIC_LRS)), np.float32)
    out = {}
    for agent in ("asap", "robust-asap"):
        config = actor_critic.agent_config(agent, **overrides(args))
        algorithm = actor_critic.make_actor_critic(config, model_set, env)

        def run(seed: jax.Array, lr: jax.Array, algorithm: Algorithm = algorithm) -> jax.Array:
            hp = algorithm.hyperparams.replace(actor_lr=lr[0], critic_lr=lr[1])
            state = algorithm.init(jax.random.key(seed), hp)
            state, _ = jax.lax.scan(
                lambda s, _: algorithm.run_chunk(s), state, length=algorithm.num_chunks
            )
            returns, _ = evaluate_grid(
                env,
                algorithm.policy(state, 0),
                grid,
                jax.random.key(10_000 + seed),
                args.episodes,
            )
            return returns.mean(-1)

        start = time.perf_counter()
        sweep = jax.jit(jax.vmap(jax.vmap(run, in_axes=(0, None)), in_axes=(None, 0)))
        means = np.asarray(sweep(jnp.arange(args.seeds), jnp.asarray(pairs)))
        print(
            f"\nstep-size grid, {agent} ({time.perf_counter() - start:.0f} s): "
            "seeds solving every length / worst (seed, length) mean return"
        )
        print("  actor_lr \\ critic_lr " + " ".join(f"{c:>10}" for c in CRITIC_LRS))
        for i, a in enumerate(ACTOR_LRS):
            cells = []
            for j in range(len(CRITIC_LRS)):
                m = means[i * len(CRITIC_LRS) + j]
                cells.append(f"{int((m >= SOLVED).all(1).sum())}/{args.seeds} {m.min():5.0f}")
            print(f"  {a:>20} " + " ".join(f"{c:>10}" for c in cells))
        out[agent] = {"pairs": pairs.tolist(), "mean_return": means.tolist()}
    return out


def overrides(args: argparse.Namespace) -> dict[str, Any]:
    chosen = {
        "max_steps": args.max_steps,
        "chunk_steps": args.chunk_steps,
        "actor_lr": args.actor_lr,
        "critic_lr": args.critic_lr,
    }
    return {k: v for k, v in chosen.items() if v is not None}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--lengths", type=int, default=10, help="pole half-lengths in 0.5-5.0")
    parser.add_argument("--episodes", type=int, default=100, help="per half-length")
    parser.add_argument(
        "--max-steps", type=int, default=None, help="env steps per run (the config's default)"
    )
    parser.add_argument(
        "--chunk-steps", type=int, default=None, help="env steps per chunk (the config's default)"
    )
    parser.add_argument("--actor-lr", type=float, default=None)
    parser.add_argument("--critic-lr", type=float, default=None)
    parser.add_argument("--grid", action="store_true", help="the step-size grid instead")
    parser.add_argument("--ropi", action="store_true", help="also batch ROPI, robust and not")
    parser.add_argument("--plot", default=None, help="write the learned partitions (PNG)")
    parser.add_argument("--out", default=None, help="write the results as JSON")
    parser.add_argument("--smoke", action="store_true", help="tiny sizes, to check it runs")
    args = parser.parse_args()
    if args.smoke:
        args.seeds, args.lengths, args.episodes = 2, 2, 2
        args.max_steps, args.chunk_steps = 200, 200

    env = envs.make("CartPole")
    lengths = np.linspace(0.5, 5.0, args.lengths)
    grid = sets.grid(env.default_params, length=lengths.tolist()).params
    model_set = sets.paper_set("CartPole", 0)
    print(f"uncertainty set of the robust agents: {model_set}")
    if args.grid:
        results: dict[str, Any] = {"grid": step_size_grid(env, grid, model_set, args)}
    else:
        results = {}
        learned = {}
        total = 0.0
        for agent in actor_critic.AGENTS:
            config = actor_critic.agent_config(agent, **overrides(args))
            algorithm = actor_critic.make_actor_critic(config, model_set, env)
            states, metrics, seconds = train_seeds(algorithm, args.seeds)
            total += seconds
            results[agent] = report(
                agent, lengths, evaluate(env, algorithm, states, grid, args.episodes), seconds
            )
            results[agent]["config"] = repr(config)
            results[agent]["final_chunk_return"] = metrics["chunk_return"][:, -1].tolist()
            learned[agent] = states.policy
        print(f"\ntraining, all three agents x {args.seeds} seeds: {total:.1f} s")
        if args.ropi:
            for robust in (False, True):
                config = ropi.RopiConfig(robust=robust)
                algorithm = ropi.make_ropi(config, model_set, env)
                states, metrics, seconds = train_seeds(algorithm, args.seeds)
                name = f"ROPI ({'robust' if robust else 'non-robust'})"
                results[name] = report(
                    name, lengths, evaluate(env, algorithm, states, grid, args.episodes), seconds
                )
                results[name]["rpvi_failures"] = int(metrics["rpvi_failures"].sum())
                results[name]["rpvi_max_contraction"] = float(metrics["rpvi_contraction"].max())
                print(
                    f"  RPVI: {results[name]['rpvi_failures']} failures, contraction ratio "
                    f"<= {results[name]['rpvi_max_contraction']:.3f}, mean iterations "
                    f"{metrics['rpvi_iterations'].mean():.0f}"
                )
        if args.plot:
            first = lambda p: jax.tree.map(lambda x: x[0], p)
            partition_plot(
                [first(learned["asap"]), first(learned["robust-asap"])],
                ["ASAP, seed 0", "robust ASAP, seed 0"],
                args.plot,
            )
            print(f"\npartition plot: {args.plot}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
