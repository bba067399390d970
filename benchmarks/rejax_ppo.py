"""Single-task PPO on CartPole-v1: robust-options next to rejax's PPO, same config, same run.

rejax 0.1.3 runs only beside gymnax 0.0.9 (gymnax 1.x's ``step`` returns six values), so it
lives in a venv of its own, whose interpreter ``--rejax-python`` (or the environment
variable ``REJAX_PYTHON``) names, as for ``rejax_dqn.py``. A venv that works on the CPU
(jax 0.10.2 there too; no older jax or flax is needed)::

    python -m venv /root/rejax-venv
    /root/rejax-venv/bin/pip install rejax==0.1.3 gymnax==0.0.9
    # brings jax/jaxlib 0.10.2, flax 0.12.8, optax 0.2.9, distrax 0.1.9, chex 0.1.92,
    # tfp-nightly, numpy 2.4.6; PPO.create, train and evaluate run as they are

The config is rejax's CartPole-v1 PPO config (``configs/gymnax/cartpole.yaml`` of the
rejax repository, ``ppo:``; not shipped in the wheel), :data:`REJAX_CONFIG`: 5 envs x 100
steps per iteration, 5 epochs of 5 minibatches (of 100), lr 7.5e-4 (constant: rejax has no
annealing), Adam (optax's eps 1e-8), gradient clip 0.5, gamma 0.99, GAE lambda 0.95, clip
0.2 (ratio and value), entropy 0.01, value 0.5, 100k env steps, tanh networks of 64 units,
no observation normalisation. Ours (:func:`our_config`) takes every one of these fields
(``anneal_lr=False``, ``adam_eps=1e-8``, ``activation="tanh"``, ``hidden_size=64``, ...).

What stays different, by design of each library:

- network: rejax's actor and critic are separate MLPs of 2 hidden layers (64 tanh), flax's
  default init (LeCun normal, zero bias); ours are separate too, at the same depth here
  (``head_layers=0``: the 2 shared layers and the task's linear output; the family's
  default, the paper's option head, adds a hidden layer of the head's own), initialised by
  variance scaling (gains sqrt 2, 0.01 for the logits, 1 for the value);
- optimiser: rejax has one Adam per network (actor loss, then critic loss, per
  minibatch), ours one Adam over both on the summed loss: the same updates, as the two
  networks share no parameter and Adam is per element; but rejax clips each gradient
  element to +-0.5 (``optax.clip``), we clip the global norm to 0.5;
- truncation: gymnax's ``done`` at the 500-step limit is a termination to rejax (no
  bootstrap); we bootstrap through a time limit from the observation reached;
- GAE: rejax bootstraps each step from the next step's stored value; ours evaluates the
  critic on every transition's next observation (the same values but at a reset);
- our acting keeps the project's per-environment bookkeeping (episode returns, the model
  each env acts in, the reset draw of its nature), which rejax has no need for.

Our CartPole-v1 is ``envs.cartpole.GYMNASIUM_V1`` (500-step episodes), the nominal model of
a one-model set (``sets.from_values(GYMNASIUM_V1, length=[0.5])``) that ``algo="ppo"``
acts in; the worker records the longest greedy episode and the training return (above 200
when training episodes run past the paper's 200 steps) to show it.

Timing: each run is a fresh process (both sides alike; without a persistent compilation
cache) that draws ``--seeds`` seeds, ``jit(vmap(train)).lower(keys)``, ``.compile()`` and
one call, so ``compile s`` (trace + lower + compile) and ``run s`` are apart; env steps/s
are all seeds' env steps / ``run s`` and / ``total s`` (compile + run). rejax's in-training
evaluation (128 episodes every 1000 steps in its config) is replaced by a no-op, as ours
has none; ``--rejax-own-eval`` keeps it. ``--repeats`` runs per side, interleaved (rejax,
ours, rejax, ours, ...; repeat ``r`` draws seeds ``first + r * seeds`` on), medians of the
timings reported. The final return: greedy (argmax of the logits) on each library's own
CartPole-v1, ``--eval-episodes`` episodes (capped at 500 steps) per seed, its mean over
every seed of every repeat.

    export REJAX_PYTHON=/root/rejax-venv/bin/python   # or --rejax-python on each command
    python benchmarks/rejax_ppo.py                     # 5 vmapped seeds x 3 repeats: 3-6 min
    python benchmarks/rejax_ppo.py --seeds 1 --repeats 5
    python benchmarks/rejax_ppo.py --out results/rejax_ppo.json
    python benchmarks/rejax_ppo.py --smoke    # one tiny run each (rejax's skipped without its venv)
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
NUM_ENVS = 5
EPISODE_STEPS = 500  # CartPole-v1's time limit, on both sides
# rejax's CartPole-v1 PPO config (configs/gymnax/cartpole.yaml, "ppo:"), eval_freq as there.
REJAX_CONFIG: dict[str, Any] = {
    "env": "CartPole-v1",
    "agent_kwargs": {"activation": "tanh"},
    "num_envs": NUM_ENVS,
    "num_steps": 100,
    "num_epochs": 5,
    "num_minibatches": 5,
    "learning_rate": 0.00075,
    "max_grad_norm": 0.5,
    "total_timesteps": TOTAL_STEPS,
    "eval_freq": 1000,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_eps": 0.2,
    "ent_coef": 0.01,
    "vf_coef": 0.5,
}
REJAX_HIDDEN = 64  # rejax's default hidden_layer_sizes (64, 64)
REJAX_ADAM_EPS = 1e-8  # optax.adam's default, which rejax uses
# The environment variable that names the rejax venv's interpreter when --rejax-python does not.
REJAX_PYTHON_VARIABLE = "REJAX_PYTHON"
# Variables that would let a run load its programs compiled by an earlier one.
CACHE_VARIABLES = ("JAX_COMPILATION_CACHE_DIR", "ROBUST_OPTIONS_TEST_CACHE")
# --smoke: both runs shrunk to two iterations of 100 env steps.
SMOKE = {"total_timesteps": 200, "num_steps": 20, "eval_freq": 100}


def timed_train(train: Any, keys: Any) -> tuple[Any, float, float]:
    """``(output, compile_s, run_s)`` of a jitted ``train(keys)``, compilation apart."""
    import jax

    start = time.perf_counter()
    compiled = train.lower(keys).compile()
    compiled_at = time.perf_counter()
    out = jax.block_until_ready(compiled(keys))
    return out, compiled_at - start, time.perf_counter() - compiled_at


def versions(packages: tuple[str, ...]) -> dict[str, str]:
    """Installed versions of ``packages`` (each side's: the venvs differ)."""
    from importlib import metadata

    return {p: metadata.version(p) for p in packages}


def rejax_worker(
    seeds: list[int], own_eval: bool, eval_episodes: int, smoke: bool
) -> dict[str, Any]:
    """One vmapped rejax PPO run over ``seeds`` (inside the rejax venv)."""
    import jax
    import jax.numpy as jnp
    from rejax import PPO
    from rejax.evaluate import evaluate

    algo = PPO.create(**{**REJAX_CONFIG, **(SMOKE if smoke else {})})
    if not own_eval:
        algo = algo.replace(eval_callback=lambda algo, ts, rng: jnp.zeros(()))
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    (ts, _), compile_s, run_s = timed_train(jax.jit(jax.vmap(algo.train)), keys)

    def greedy_returns(actor_params: Any, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        def greedy(obs: jax.Array, rng: jax.Array) -> jax.Array:
            del rng
            dist = algo.actor.apply(actor_params, obs[None], method="_action_dist")
            return jnp.argmax(dist.logits, axis=-1)[0]

        return evaluate(greedy, key, algo.env, algo.env_params, eval_episodes, EPISODE_STEPS)

    eval_keys = jnp.stack([jax.random.PRNGKey(10_000 + s) for s in seeds])
    lengths, returns = jax.jit(jax.vmap(greedy_returns))(ts.actor_ts.params, eval_keys)
    return {
        "seeds": seeds,
        "compile_s": compile_s,
        "run_s": run_s,
        "env_steps": int(jnp.sum(ts.global_step)),
        "final_returns": [float(r) for r in jnp.mean(returns, axis=1)],
        "longest_eval_episode": int(jnp.max(lengths)),
        "versions": versions(("rejax", "gymnax", "jax", "flax", "optax", "distrax")),
    }


def our_config(smoke: bool = False) -> Any:
    """rejax's config (:data:`REJAX_CONFIG`) in our :class:`ACConfig`, field by field."""
    from robust_options.actor_critic import ACConfig

    r = {**REJAX_CONFIG, **(SMOKE if smoke else {})}
    return ACConfig(
        algo="ppo",
        tasks=("CartPole",),
        max_steps=r["total_timesteps"],
        chunk_steps=r["total_timesteps"],  # one chunk: the whole run in one scan
        num_models=1,
        num_envs=r["num_envs"],
        num_steps=r["num_steps"],
        num_epochs=r["num_epochs"],
        num_minibatches=r["num_minibatches"],
        hidden_size=REJAX_HIDDEN,
        head_layers=0,  # rejax's two hidden layers: the shared trunk, no layer of the head's own
        activation=r["agent_kwargs"]["activation"],
        normalize_observations=False,
        learning_rate=r["learning_rate"],
        anneal_lr=False,
        adam_eps=REJAX_ADAM_EPS,
        max_grad_norm=r["max_grad_norm"],
        gamma=r["gamma"],
        gae_lambda=r["gae_lambda"],
        clip_eps=r["clip_eps"],
        vf_coef=r["vf_coef"],
        ent_coef=r["ent_coef"],
    )


def ours_worker(seeds: list[int], eval_episodes: int, smoke: bool) -> dict[str, Any]:
    """One vmapped robust-options PPO run over ``seeds`` on CartPole-v1 (500 steps)."""
    import jax
    import jax.numpy as jnp

    from robust_options.actor_critic import make_ppo
    from robust_options.algorithm import Algorithm
    from robust_options.envs import cartpole, sets
    from robust_options.evaluate import evaluate_grid

    config = our_config(smoke)
    nominal = cartpole.GYMNASIUM_V1
    model_set = sets.from_values(nominal, length=[float(nominal.length)])
    ppo = make_ppo(config, (model_set,))
    algorithm = Algorithm(config, {"CartPole": model_set}, ppo.init, ppo.run_chunk,
                          config.num_chunks, ppo.greedy_policy)  # fmt: skip
    keys = jax.vmap(jax.random.key)(jnp.asarray(seeds))
    (state, metrics), compile_s, run_s = timed_train(jax.jit(jax.vmap(algorithm.train)), keys)

    env = ppo.envs[0]
    grid = jax.tree.map(lambda x: jnp.asarray(x)[None], nominal)

    def greedy_returns(state: Any, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        returns, lengths = evaluate_grid(env, ppo.greedy_policy(state, 0), grid, key, eval_episodes)
        return returns[0], lengths[0]

    eval_keys = jax.vmap(jax.random.key)(10_000 + jnp.asarray(seeds))
    returns, lengths = jax.jit(jax.vmap(greedy_returns))(state, eval_keys)
    return {
        "seeds": seeds,
        "compile_s": compile_s,
        "run_s": run_s,
        "env_steps": int(jnp.sum(metrics["env_steps"][:, -1, 0])),
        "final_returns": [float(r) for r in jnp.mean(returns, axis=1)],
        "longest_eval_episode": int(jnp.max(lengths)),
        "train_episode_return": [float(r) for r in metrics["episode_return"][:, -1, 0]],
        "versions": versions(("robust-options", "jax", "flax", "optax")),
    }


def run_worker(
    side: str, python: str, seeds: list[int], eval_episodes: int, own_eval: bool, smoke: bool
) -> dict[str, Any]:
    """A worker (``side``: ``rejax`` or ``ours``) in a fresh process; its JSON result."""
    command = [python, __file__, "--worker", side, "--worker-seeds", *map(str, seeds)]
    command += ["--eval-episodes", str(eval_episodes)]
    if own_eval:
        command.append("--rejax-own-eval")
    if smoke:
        command.append("--smoke")
    env = dict(os.environ)
    if not smoke:  # a real run compiles from scratch (the smoke test shares its cache)
        for name in CACHE_VARIABLES:
            env.pop(name, None)
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, check=False, env=env)
    if done.returncode != 0:
        raise RuntimeError(f"{side} worker failed:\n{done.stderr[-3000:]}")
    result = json.loads(done.stdout.strip().splitlines()[-1])
    result["process_s"] = time.perf_counter() - start
    result["load_after"] = os.getloadavg()[0]
    return result


def summarise(name: str, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Medians over repeats of the timings and rates; the returns over every seed."""
    med = lambda f: statistics.median(f(r) for r in runs)
    returns = [x for r in runs for x in r["final_returns"]]
    return {
        "name": name,
        "repeats": len(runs),
        "vmapped_seeds": len(runs[0]["seeds"]),
        "env_steps": runs[0]["env_steps"],
        "compile_s": med(lambda r: r["compile_s"]),
        "run_s": med(lambda r: r["run_s"]),
        "total_s": med(lambda r: r["compile_s"] + r["run_s"]),
        "steps_per_s": med(lambda r: r["env_steps"] / r["run_s"]),
        "steps_per_s_total": med(lambda r: r["env_steps"] / (r["compile_s"] + r["run_s"])),
        "return_mean": statistics.fmean(returns),
        "return_min": min(returns),
        "return_max": max(returns),
        "solved_seeds": sum(x >= 500 for x in returns) / len(returns),
        "returns": returns,
    }


def table(rows: list[dict[str, Any]], reference: dict[str, Any]) -> str:
    """A markdown table of the summaries, with rates relative to ``reference``."""
    lines = [
        "| implementation | seeds x repeats | compile s | run s | total s | env steps/s (run) "
        "| env steps/s (total) | vs rejax (run) | vs rejax (total) "
        "| greedy return, mean [min, max] | seeds at 500 |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['name']} | {r['vmapped_seeds']} x {r['repeats']} | {r['compile_s']:.1f} "
            f"| {r['run_s']:.1f} | {r['total_s']:.1f} | {r['steps_per_s']:,.0f} "
            f"| {r['steps_per_s_total']:,.0f} "
            f"| {r['steps_per_s'] / reference['steps_per_s']:.2f}x "
            f"| {r['steps_per_s_total'] / reference['steps_per_s_total']:.2f}x "
            f"| {r['return_mean']:.1f} [{r['return_min']:.0f}, {r['return_max']:.0f}] "
            f"| {r['solved_seeds']:.0%} |"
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
    print(f"ours: {json.dumps(run_worker('ours', sys.executable, [0, 1], 2, False, True))}")
    problem = rejax_python_problem(rejax_python)
    if problem:
        print(f"rejax skipped: {problem}")
        return
    print(f"rejax: {json.dumps(run_worker('rejax', rejax_python, [0, 1], 2, False, True))}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5, help="vmapped seeds in each run")
    parser.add_argument("--repeats", type=int, default=3, help="runs per side, interleaved")
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--eval-episodes", type=int, default=100, help="greedy, per seed")
    parser.add_argument(
        "--rejax-python",
        default=os.environ.get(REJAX_PYTHON_VARIABLE) or None,
        metavar="PATH",
        help=f"python of the rejax venv (default: ${REJAX_PYTHON_VARIABLE}; required but "
        "for --smoke)",
    )
    parser.add_argument("--rejax-own-eval", action="store_true", help="keep rejax's evaluation")
    parser.add_argument("--out", default=None, help="write a new .json with every run")
    parser.add_argument("--worker", choices=("rejax", "ours"), help=argparse.SUPPRESS)
    parser.add_argument("--worker-seeds", type=int, nargs="+", default=[0], help=argparse.SUPPRESS)
    parser.add_argument("--smoke", action="store_true", help="one tiny run each: check it runs")
    args = parser.parse_args()
    if args.worker == "rejax":
        seeds, episodes = args.worker_seeds, args.eval_episodes
        print(json.dumps(rejax_worker(seeds, args.rejax_own_eval, episodes, args.smoke)))
        return
    if args.worker == "ours":
        print(json.dumps(ours_worker(args.worker_seeds, args.eval_episodes, args.smoke)))
        return
    if args.smoke:
        smoke(args.rejax_python)
        return
    if args.out and os.path.exists(args.out):
        raise SystemExit(f"error: {args.out} exists; refusing to overwrite it")
    problem = rejax_python_problem(args.rejax_python)
    if problem:
        parser.error(problem)

    load_before = os.getloadavg()
    runs: dict[str, list[dict[str, Any]]] = {"rejax": [], "ours": []}
    pythons = {"rejax": args.rejax_python, "ours": sys.executable}
    for rep in range(args.repeats):
        first = args.first_seed + rep * args.seeds
        seeds = list(range(first, first + args.seeds))
        for side in ("rejax", "ours"):
            result = run_worker(
                side, pythons[side], seeds, args.eval_episodes, args.rejax_own_eval, False
            )
            runs[side].append(result)
            print(f"repeat {rep} {side}: {json.dumps(result)}", flush=True)

    summaries = [summarise(name, rs) for name, rs in runs.items()]
    evaluation = "own evaluation" if args.rejax_own_eval else "no evaluation"
    summaries[0]["name"] = f"rejax ({evaluation})"
    summaries[1]["name"] = "robust-options ppo"
    print()
    print(table(summaries, summaries[0]))
    ratio = summaries[1]["steps_per_s"] / summaries[0]["steps_per_s"]
    ratio_total = summaries[1]["steps_per_s_total"] / summaries[0]["steps_per_s_total"]
    print(f"\nours / rejax env steps/s: {ratio:.2f}x (run), {ratio_total:.2f}x (compile + run)")
    load_after = os.getloadavg()
    print(f"load average before {load_before}, after {load_after}; "
          f"{os.cpu_count()} CPUs, {platform.processor() or 'cpu'}")  # fmt: skip
    if args.out:
        record = {
            "command": sys.argv,
            "load_before": load_before,
            "load_after": load_after,
            "rejax_config": REJAX_CONFIG,
            "our_config": dataclasses.asdict(our_config()),
            "summaries": summaries,
            "runs": runs,
        }
        with open(args.out, "x") as f:
            json.dump(record, f, indent=2, default=str)


if __name__ == "__main__":
    main()
