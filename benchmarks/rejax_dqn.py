"""Single-task DQN on CartPole-v1: robust-options next to rejax's DQN, same config, same run.

rejax 0.1.3 runs only beside gymnax 0.0.9 (gymnax 1.x's ``step`` returns six values), so it
lives in a venv of its own, whose interpreter ``--rejax-python`` (or the environment
variable ``REJAX_PYTHON``) names, and this script runs itself there as a worker
(``--worker``) in a subprocess per seed. The config is rejax's CartPole-v1 DQN config
(``configs/gymnax/cartpole.yaml`` of the rejax repository; not shipped in the wheel):
dueling, double DQN, 10 envs, buffer 50k, fill 5k, batch 100, 5 updates per iteration, lr
1e-3, gradient clip 10, polyak 0.98 (rejax's ``polyak`` is the weight of the *old* target,
so our ``target_tau`` is 0.02), epsilon 1 to 0.05 over half the steps, gamma 0.99, 100k env
steps.

What stays different, by design of each library:

- network: rejax's is 2 hidden layers of 64 swish units; ours is the paper's 3 ReLU layers
  of ``--hidden`` units (64: close to rejax's size; 128: the project's default);
- loss: rejax's L2; ours Huber with ``huber_delta`` 1e6, i.e. the same L2 in practice;
- clipping: rejax's ``optax.clip`` (per element, at 10); ours global-norm 10;
- truncation: rejax treats a time limit as termination; we bootstrap through it;
- before the buffer is filled rejax acts uniformly; we act epsilon-greedily (epsilon is
  about 0.9 by then).

``--variants`` adds rows of ours that leave rejax's config in one or two fields
(:data:`VARIANTS`), such as the project's own defaults for the rate and the loss.

Timing: each run is ``jit(train).lower(key)``, ``.compile()`` and one call, so ``compile
s`` (trace + lower + compile) and ``run s`` (training only) are separate; env steps/s are
100k / ``run s`` (and / ``total s`` with the compile). rejax's in-training evaluation
(128 episodes every 2500 steps in its config) is replaced by a no-op, as ours has none;
``--rejax-own-eval`` keeps it instead. Seeds run interleaved (rejax seed 0, ours seed 0,
rejax seed 1, ...), so both sides see the same load; medians over seeds are reported.
The final greedy return is the mean over ``--eval-episodes`` episodes of the final
network, greedy, on each library's own CartPole-v1 (500 steps).

    export REJAX_PYTHON=/path/to/rejax-venv/bin/python   # or --rejax-python on each command
    python benchmarks/rejax_dqn.py          # seeds 0-4, hidden 64, rejax + anneal: ~10 minutes
    python benchmarks/rejax_dqn.py --seeds 3 --hidden 64 128 --variants rejax
    python benchmarks/rejax_dqn.py --seeds 2 --first-seed 3 --variants rejax anneal anneal+huber
    python benchmarks/rejax_dqn.py --out results/rejax_dqn.json
    python benchmarks/rejax_dqn.py --smoke    # one tiny run each (rejax's skipped without its venv)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from typing import Any

TOTAL_STEPS = 100_000
NUM_ENVS = 10
# rejax's CartPole-v1 DQN config (configs/gymnax/cartpole.yaml), eval_freq as there.
REJAX_CONFIG: dict[str, Any] = {
    "env": "CartPole-v1",
    "agent": "DuelingQNetwork",
    "agent_kwargs": {"activation": "swish"},
    "num_envs": NUM_ENVS,
    "buffer_size": 50_000,
    "fill_buffer": 5_000,
    "batch_size": 100,
    "max_grad_norm": 10.0,
    "learning_rate": 1e-3,
    "num_epochs": 5,
    "total_timesteps": TOTAL_STEPS,
    "eval_freq": 2_500,
    "polyak": 0.98,
    "eps_start": 1.0,
    "eps_end": 0.05,
    "exploration_fraction": 0.5,
    "gamma": 0.99,
    "ddqn": True,
    "normalize_observations": False,
}
# The environment variable that names the rejax venv's interpreter when --rejax-python does not.
REJAX_PYTHON_VARIABLE = "REJAX_PYTHON"
# --smoke: both configs shrunk to a run of seconds.
REJAX_SMOKE = {"total_timesteps": 200, "fill_buffer": 100, "buffer_size": 200, "eval_freq": 200}
OURS_SMOKE = {"max_steps": 200, "chunk_steps": 200, "learning_starts": 50, "buffer_size": 200,
              "exploration_steps": 100}  # fmt: skip
# Our rows: rejax's config, or it with the project's defaults in one or two fields.
VARIANTS: dict[str, dict[str, Any]] = {
    "rejax": {},
    "anneal": {"anneal_lr": True},  # the rate decays linearly to 0 over the run
    "anneal+huber": {"anneal_lr": True, "huber_delta": 10.0},  # and the project's Huber loss
}


def timed_train(train: Any, key: Any) -> tuple[Any, float, float]:
    """``(output, compile_s, run_s)`` of a jitted ``train(key)``, compilation apart."""
    import jax

    start = time.perf_counter()
    compiled = train.lower(key).compile()
    compiled_at = time.perf_counter()
    out = jax.block_until_ready(compiled(key))
    return out, compiled_at - start, time.perf_counter() - compiled_at


def rejax_worker(seed: int, own_eval: bool, eval_episodes: int, smoke: bool) -> dict[str, Any]:
    """One rejax DQN run (inside the rejax venv): timings and final greedy return."""
    import jax
    import jax.numpy as jnp
    from rejax import DQN
    from rejax.evaluate import evaluate

    algo = DQN.create(**{**REJAX_CONFIG, **(REJAX_SMOKE if smoke else {})})
    if not own_eval:
        algo = algo.replace(eval_callback=lambda algo, ts, rng: jnp.zeros(()))
    (ts, _), compile_s, run_s = timed_train(jax.jit(algo.train), jax.random.PRNGKey(seed))

    def greedy(obs: jax.Array, rng: jax.Array) -> jax.Array:
        del rng
        return jnp.argmax(algo.agent.apply(ts.q_ts.params, obs[None]), axis=-1)[0]

    _, returns = evaluate(
        greedy, jax.random.PRNGKey(10_000 + seed), algo.env, algo.env_params, eval_episodes, 500
    )
    return {
        "compile_s": compile_s,
        "run_s": run_s,
        "env_steps": int(ts.global_step),
        "final_return": float(jnp.mean(returns)),
        "versions": versions(("rejax", "gymnax", "jax", "flax", "optax")),
    }


def run_rejax(
    python: str, seed: int, own_eval: bool, eval_episodes: int, smoke: bool = False
) -> dict[str, Any]:
    """:func:`rejax_worker` in a subprocess of the rejax venv; its JSON result."""
    command = [python, __file__, "--worker", "--worker-seed", str(seed)]
    command += ["--eval-episodes", str(eval_episodes)]
    if own_eval:
        command.append("--rejax-own-eval")
    if smoke:
        command.append("--smoke")
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"rejax worker failed:\n{done.stderr[-3000:]}")
    result = json.loads(done.stdout.strip().splitlines()[-1])
    result["process_s"] = time.perf_counter() - start
    return result


def our_config(hidden: int, variant: str = "rejax", smoke: bool = False) -> Any:
    """rejax's config in our :class:`robust_options.qlearning.DQNConfig` (single task), with the
    changes of ``variant`` (:data:`VARIANTS`) and of ``smoke`` (:data:`OURS_SMOKE`)."""
    from robust_options.qlearning import DQNConfig

    config = DQNConfig(
        algo="dqn",
        tasks=("CartPole",),
        total_episodes=None,
        max_steps=TOTAL_STEPS,
        chunk_steps=TOTAL_STEPS,
        num_models=1,
        num_envs=NUM_ENVS,
        updates_per_step=REJAX_CONFIG["num_epochs"],
        double_dqn=True,
        dueling=True,
        hidden_size=hidden,
        learning_rate=REJAX_CONFIG["learning_rate"],
        anneal_lr=False,
        max_grad_norm=REJAX_CONFIG["max_grad_norm"],
        gamma=REJAX_CONFIG["gamma"],
        huber_delta=1e6,  # quadratic for every error seen: rejax's L2 loss
        buffer_size=REJAX_CONFIG["buffer_size"],
        batch_size=REJAX_CONFIG["batch_size"],
        learning_starts=REJAX_CONFIG["fill_buffer"],
        train_every=1,
        target_update_every=1,
        target_tau=round(1.0 - REJAX_CONFIG["polyak"], 6),
        epsilon_start=REJAX_CONFIG["eps_start"],
        epsilon_end=REJAX_CONFIG["eps_end"],
        exploration_steps=int(REJAX_CONFIG["exploration_fraction"] * TOTAL_STEPS),
    )
    return dataclasses.replace(config, **VARIANTS[variant], **(OURS_SMOKE if smoke else {}))


def run_ours(
    seed: int, hidden: int, variant: str, eval_episodes: int, smoke: bool = False
) -> dict[str, Any]:
    """One robust-options run on CartPole-v1: timings and final greedy return."""
    import jax
    import jax.numpy as jnp

    from robust_options import envs, qlearning
    from robust_options.envs.sets import paper_set
    from robust_options.evaluate import evaluate_grid

    config = our_config(hidden, variant, smoke)
    nominal = envs.cartpole.GYMNASIUM_V1
    dqn = qlearning.make_dqn(config, (paper_set("CartPole", 0, 1, nominal=nominal),))
    (runner, metrics), compile_s, run_s = timed_train(jax.jit(dqn.train), jax.random.key(seed))
    grid = jax.tree.map(lambda x: jnp.asarray(x)[None], nominal)
    returns, _ = jax.jit(evaluate_grid, static_argnums=(0, 1, 4))(
        dqn.agent.envs[0],
        dqn.agent.greedy_policy(runner.params, 0),
        grid,
        jax.random.key(10_000 + seed),
        eval_episodes,
    )
    return {
        "compile_s": compile_s,
        "run_s": run_s,
        "env_steps": int(runner.env_steps[0]),
        "updates": int(runner.updates),
        "final_return": float(jnp.mean(returns)),
        "train_episode_return": float(metrics["episode_return"][-1, 0]),
    }


def versions(packages: tuple[str, ...]) -> dict[str, str]:
    """Installed versions of ``packages`` (recorded with rejax's runs: its venv differs)."""
    from importlib import metadata

    return {p: metadata.version(p) for p in packages}


def summarise(name: str, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Medians over seeds of the timings and rates; mean and spread of the returns."""
    med = lambda k: statistics.median(r[k] for r in runs)
    returns = [r["final_return"] for r in runs]
    return {
        "name": name,
        "seeds": len(runs),
        "compile_s": med("compile_s"),
        "run_s": med("run_s"),
        "total_s": statistics.median(r["compile_s"] + r["run_s"] for r in runs),
        "steps_per_s": statistics.median(r["env_steps"] / r["run_s"] for r in runs),
        "steps_per_s_total": statistics.median(
            r["env_steps"] / (r["compile_s"] + r["run_s"]) for r in runs
        ),
        "return_mean": statistics.fmean(returns),
        "return_min": min(returns),
        "return_max": max(returns),
        "returns": returns,
    }


def table(rows: list[dict[str, Any]], reference: dict[str, Any]) -> str:
    """A markdown table of the summaries, with rates relative to ``reference``."""
    lines = [
        "| implementation | seeds | compile s | run s | total s | env steps/s (run) "
        "| env steps/s (total) | vs rejax (run) | vs rejax (total) "
        "| greedy return, mean [min, max] |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['name']} | {r['seeds']} | {r['compile_s']:.1f} | {r['run_s']:.1f} "
            f"| {r['total_s']:.1f} | {r['steps_per_s']:,.0f} | {r['steps_per_s_total']:,.0f} "
            f"| {r['steps_per_s'] / reference['steps_per_s']:.2f}x "
            f"| {r['steps_per_s_total'] / reference['steps_per_s_total']:.2f}x "
            f"| {r['return_mean']:.1f} [{r['return_min']:.0f}, {r['return_max']:.0f}] |"
        )
    return "\n".join(lines)


def rejax_python_problem(rejax_python: str | None) -> str | None:
    """Why ``rejax_python`` cannot run the rejax worker (``None``: it can, as far as known)."""
    if not rejax_python:
        return (
            f"no rejax interpreter given: pass --rejax-python PATH or set "
            f"{REJAX_PYTHON_VARIABLE}=PATH, the python of a venv with rejax 0.1.3 and gymnax "
            "0.0.9 (benchmarks/README.md)"
        )
    if not os.path.exists(rejax_python):
        return (
            f"the rejax interpreter {rejax_python} (--rejax-python or {REJAX_PYTHON_VARIABLE}) "
            "does not exist (benchmarks/README.md sets up its venv)"
        )
    return None


def smoke(rejax_python: str | None) -> None:
    """One tiny run of ours, and of rejax's where its venv is given and exists."""
    print(f"ours: {json.dumps(run_ours(0, 16, 'rejax', 2, smoke=True))}")
    problem = rejax_python_problem(rejax_python)
    if problem:
        print(f"rejax skipped: {problem}")
        return
    print(f"rejax: {json.dumps(run_rejax(rejax_python, 0, False, 2, smoke=True))}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5, help="seeds per implementation")
    parser.add_argument("--first-seed", type=int, default=0, help="seeds first..first+N-1")
    parser.add_argument("--hidden", type=int, nargs="+", default=[64], help="our hidden sizes")
    parser.add_argument(
        "--variants",
        nargs="+",
        default=["rejax", "anneal"],
        choices=sorted(VARIANTS),
        help="our configs",
    )
    parser.add_argument("--eval-episodes", type=int, default=100)
    parser.add_argument(
        "--rejax-python",
        default=os.environ.get(REJAX_PYTHON_VARIABLE) or None,
        metavar="PATH",
        help=f"python of the rejax venv (default: ${REJAX_PYTHON_VARIABLE}; required but "
        "for --smoke)",
    )
    parser.add_argument("--rejax-own-eval", action="store_true", help="keep rejax's evaluation")
    parser.add_argument("--out", default=None, help="write a new .json with every run")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--worker-seed", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--smoke", action="store_true", help="one tiny run each: check it runs")
    args = parser.parse_args()
    if args.worker:
        result = rejax_worker(args.worker_seed, args.rejax_own_eval, args.eval_episodes, args.smoke)
        print(json.dumps(result))
        return
    if args.smoke:
        smoke(args.rejax_python)
        return
    if args.out and os.path.exists(args.out):
        raise SystemExit(f"error: {args.out} exists; refusing to overwrite it")
    problem = rejax_python_problem(args.rejax_python)
    if problem:
        parser.error(problem)

    runs: dict[str, list[dict[str, Any]]] = {"rejax": []}
    ours = [(h, v) for h in args.hidden for v in args.variants]
    runs.update({f"ours hidden {h}, {v}": [] for h, v in ours})
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        result = run_rejax(args.rejax_python, seed, args.rejax_own_eval, args.eval_episodes)
        runs["rejax"].append(result)
        print(f"seed {seed} rejax: {json.dumps(result)}", flush=True)
        for h, v in ours:
            result = run_ours(seed, h, v, args.eval_episodes)
            runs[f"ours hidden {h}, {v}"].append(result)
            print(f"seed {seed} ours hidden {h}, {v}: {json.dumps(result)}", flush=True)

    summaries = [summarise(name, rs) for name, rs in runs.items()]
    rejax_name = "rejax (own evaluation)" if args.rejax_own_eval else "rejax (no evaluation)"
    summaries[0]["name"] = rejax_name
    print()
    print(table(summaries, summaries[0]))
    print(f"\nload average at the end: {os.getloadavg()}; {platform.processor() or 'cpu'}")
    if args.out:
        with open(args.out, "x") as f:
            json.dump({"command": sys.argv, "summaries": summaries, "runs": runs}, f, indent=2)


if __name__ == "__main__":
    main()
