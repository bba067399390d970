"""The paper's robustness sweeps for the deep agents, end to end, against two references.

The workload, the paper's sweep of its deep agents: DQN, Option-DQN and RO-DQN x 5 seeds,
over the paper's grids (10 pole half-lengths 0.5-5.0 m for CartPole, 10 link-1 masses
1.0-5.5 kg for Acrobot, plus each task's nominal model) x 100 episodes, greedy actions.
Three ways, timed end to end with compilation included (``jax.clear_caches()`` before
each):

- ``ours``: ``robust_options.sweep.evaluate_run``, what ``eval_sweep.py`` runs: one jitted
  ``vmap`` over seeds x settings x episodes per (agent, task).
- ``per-setting jit``: the same ``evaluate_grid`` jitted once per (agent, task) and called
  once per (seed, setting), 100 episodes vmapped in each call.
- ``gymnasium loop``: gymnasium's numpy CartPole / Acrobot (set to the same parameters,
  200 / 500 steps, torques [-1, +1]) stepped in Python, the action from the same network
  (one jitted call per step); ``--gym-episodes`` episodes at the first and last setting of
  each task for one agent, then extrapolated per episode step to the sweep's step count.

Agents come from saved runs (``--runs``: directories of train.py's dqn, odqn, rodqn, e.g. a
reproduction's ``runs/``) or, without ``--runs``, from freshly initialised networks. The
number of episode steps is printed (untrained CartPole networks fall within ~10 steps, so
prefer trained runs). Episode steps are read off the returns: CartPole pays 1 per step;
Acrobot -1 per step but 0 on the terminal one.

    python benchmarks/sweep_eval.py --runs reproduction/runs   # the BENCHMARKS.md numbers
    python benchmarks/sweep_eval.py                            # fresh networks
    python benchmarks/sweep_eval.py --runs reproduction/runs --skip-per-setting
    python benchmarks/sweep_eval.py --smoke      # one fresh dqn, 2 episodes: check it runs
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from typing import Any

import gymnasium
import jax
import numpy as np

from robust_options import algorithms, envs, sweep
from robust_options.envs import sets
from robust_options.evaluate import evaluate_grid

AGENTS = ("dqn", "odqn", "rodqn")
TASKS = ("CartPole", "Acrobot")
# --smoke: a small fresh network and buffer (the sweep does not depend on either's size).
SMOKE_CONFIG = {"hidden_size": 16, "buffer_size": 200, "batch_size": 8, "learning_starts": 50}


def load_agents(
    runs: str | None, seeds: int, agents: tuple[str, ...] = AGENTS, config: dict | None = None
) -> dict[str, tuple[Any, Any]]:
    """``agent -> (algorithm, batched state)``: saved runs, or fresh networks of ``seeds`` seeds."""
    out = {}
    for agent in agents:
        if runs:
            algorithm, state, _ = algorithms.restore(os.path.join(runs, agent))
        else:
            algorithm = algorithms.make_train(agent, dict(config or {}))
            keys = jax.random.split(jax.random.key(0), seeds)
            state = jax.jit(jax.vmap(algorithm.start))(keys)
        out[agent] = (algorithm, state)
    return out


def episode_steps(task: str, returns: np.ndarray) -> np.ndarray:
    """Steps of each episode from its return (see the module docstring)."""
    if envs.TASKS[task].reward_per_step > 0:
        return returns
    horizon = int(envs.TASKS[task].params_type().max_steps_in_episode)
    return np.where(returns <= -horizon, horizon, 1 - returns)


def ours(
    agents: dict[str, tuple[Any, Any]], episodes: int, max_batch: int
) -> dict[str, np.ndarray]:
    """``eval_sweep.py``'s computation; ``(agent, task) -> returns (seeds, settings, episodes)``."""
    out = {}
    for agent, (algorithm, state) in agents.items():
        for task in TASKS:
            s = sweep.evaluate_run(algorithm, state, task, sweep.paper_grid(task),
                                   episodes=episodes, seed=0, max_batch=max_batch)  # fmt: skip
            out[f"{agent}/{task}"] = np.concatenate([s.nominal[:, None], s.returns], axis=1)
    return out


def grid_params(algorithm: Any, task: str) -> Any:
    """The nominal model followed by the paper's grid, batched (as ``evaluate_run`` orders it)."""
    nominal = algorithm.sets[task].nominal
    grid = sets.grid(nominal, **{k: list(v) for k, v in sweep.paper_grid(task).items()})
    return jax.tree.map(
        lambda n, g: np.concatenate([np.asarray(n)[None], np.asarray(g)]), nominal, grid.params
    )


def per_setting(agents: dict[str, tuple[Any, Any]], episodes: int) -> dict[str, np.ndarray]:
    """The same returns, one jitted call per (agent, task, seed, setting)."""
    out = {}
    for agent, (algorithm, state) in agents.items():
        for index, task in enumerate(TASKS):
            env, params = envs.make(task), grid_params(algorithm, task)

            def one(
                seed_state: Any, setting: Any, env=env, index=index, algorithm=algorithm
            ) -> Any:
                policy = algorithm.policy(seed_state, index)
                grid = jax.tree.map(lambda x: x[None], setting)
                return evaluate_grid(env, policy, grid, jax.random.key(0), episodes)[0][0]

            call = jax.jit(one)
            num_seeds = jax.tree.leaves(state)[0].shape[0]
            num_settings = jax.tree.leaves(params)[0].shape[0]
            out[f"{agent}/{task}"] = np.array([
                [np.asarray(call(jax.tree.map(lambda x, s=s: x[s], state),
                                 jax.tree.map(lambda x, i=i: x[i], params)))
                 for i in range(num_settings)]
                for s in range(num_seeds)
            ])  # fmt: skip
    return out


def gymnasium_env(task: str, setting: dict[str, float]) -> gymnasium.Env:
    """gymnasium's own env at the paper's settings and the given parameter."""
    if task == "CartPole":
        env = gymnasium.make("CartPole-v1", max_episode_steps=200)
        core = env.unwrapped
        core.length = setting["length"]
        core.polemass_length = core.masspole * core.length  # derived: must follow length
        return env
    env = gymnasium.make("Acrobot-v1", max_episode_steps=500)
    env.unwrapped.LINK_MASS_1 = setting["link_mass_1"]
    env.unwrapped.AVAIL_TORQUE = [-1.0, 1.0]
    return env


def gymnasium_loop(algorithm: Any, state: Any, episodes: int) -> tuple[float, int]:
    """Seconds and episode steps of seed 0 in gymnasium at each task's first and last setting."""
    seconds, steps = 0.0, 0
    seed_state = jax.tree.map(lambda x: x[0], state)
    for index, task in enumerate(TASKS):
        policy = algorithm.policy(seed_state, index)
        act = jax.jit(policy.act)
        field, values = next(iter(sweep.paper_grid(task).items()))
        for value in (values[0], values[-1]):
            env = gymnasium_env(task, {field: float(value)})
            key = jax.random.key(0)
            tic = time.perf_counter()
            for episode in range(episodes):
                obs, _ = env.reset(seed=episode)
                carry = policy.start(None)  # the agents are memoryless: no model to tell
                done = False
                while not done:
                    action, carry = act(key, obs, carry)
                    obs, _, terminated, truncated, _ = env.step(int(action))
                    done, steps = terminated or truncated, steps + 1
            seconds += time.perf_counter() - tic
    return seconds, steps


def timed(fn: Any, *args: Any) -> tuple[float, Any]:
    jax.clear_caches()
    tic = time.perf_counter()
    result = fn(*args)
    return time.perf_counter() - tic, result


def machine() -> str:
    model = "unknown CPU"
    if os.path.exists("/proc/cpuinfo"):
        with open("/proc/cpuinfo") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        model = names[0] if names else model
    versions = f"Python {platform.python_version()}, jax {jax.__version__}"
    return f"{os.cpu_count()} CPUs ({model}), {versions}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", default=None, help="directory holding dqn/, odqn/, rodqn/ runs")
    parser.add_argument("--seeds", type=int, default=5, help="seeds of fresh networks")
    parser.add_argument("--episodes", type=int, default=100, help="episodes per setting")
    parser.add_argument("--repeats", type=int, default=1, help="timed runs of each; medians")
    parser.add_argument("--gym-episodes", type=int, default=3, help="per setting, gymnasium")
    parser.add_argument(
        "--max-batch", type=int, default=1 << 18, help="eval_sweep.py's --max-batch for ours"
    )
    parser.add_argument("--skip-per-setting", action="store_true", help="skip that reference")
    parser.add_argument("--smoke", action="store_true", help="one fresh dqn, tiny: check it runs")
    args = parser.parse_args()
    print(machine())
    print(f"load average at start: {os.getloadavg()}")
    if args.smoke:
        args.runs, args.seeds, args.episodes, args.gym_episodes = None, 1, 2, 1
        agents = load_agents(None, 1, ("dqn",), SMOKE_CONFIG)
    else:
        agents = load_agents(args.runs, args.seeds)
    times: dict[str, list[float]] = {"ours": [], "per-setting jit": []}
    for _ in range(args.repeats):
        seconds, returns = timed(ours, agents, args.episodes, args.max_batch)
        times["ours"].append(seconds)
        if not args.skip_per_setting:
            seconds, reference = timed(per_setting, agents, args.episodes)
            times["per-setting jit"].append(seconds)
            for name, r in returns.items():
                np.testing.assert_array_equal(r, reference[name], err_msg=name)
    gym_seconds, gym_steps = gymnasium_loop(*agents["dqn"], args.gym_episodes)
    total_steps = sum(int(episode_steps(n.split("/")[1], r).sum()) for n, r in returns.items())
    print(f"\nsource: {'saved runs in ' + args.runs if args.runs else 'fresh networks'}")
    for name, r in returns.items():
        steps = episode_steps(name.split("/")[1], r)
        shape = " x ".join(map(str, (r.shape[1], r.shape[0], r.shape[2])))
        print(f"  {name:<14} settings x seeds x episodes {shape}, mean return "
              f"{r.mean():7.1f}, mean episode {steps.mean():5.1f} steps")  # fmt: skip
    print(f"  episode steps in the whole sweep: {total_steps:,}")
    median = statistics.median(times["ours"])
    rate = total_steps / median / 1e6
    label = f"ours (--max-batch {args.max_batch}, compile included)"
    print(f"\n{label}: {median:.1f} s, {rate:.2f}M steps/s")
    if times["per-setting jit"]:
        ref = statistics.median(times["per-setting jit"])
        print(f"per-setting jit: {ref:.1f} s (same returns); ours is {ref / median:.1f}x faster")
    per_step = gym_seconds / gym_steps
    print(f"gymnasium loop: {gym_steps:,} steps in {gym_seconds:.1f} s = {per_step * 1e6:.0f} us "
          f"per step; the sweep would take {per_step * total_steps:.0f} s, "
          f"{per_step * total_steps / median:.0f}x ours")  # fmt: skip
    print(f"times of each repeat: {times}")
    print(f"load average at end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
