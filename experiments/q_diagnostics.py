"""Q-values of a saved deep run on its own replay data: level, range and action gap.

Why RO-DQN does not learn Acrobot (REPRODUCTION.md): if the robust value is flat at
``-1 / (1 - gamma)`` (the goal never reached under the worst model), greedy actions have
nothing to choose between. This prints, per seed and task, the online network's Q-values
on ``--samples`` transitions drawn from the run's replay buffer, the mean gap between the
two actions' values, the mean TD target, and how often each model of the task's set gives
the lowest backup (the model the robust min picks).

    python experiments/q_diagnostics.py reproduction/runs/rodqn reproduction/runs/odqn
    python experiments/q_diagnostics.py --smoke     # a tiny run of its own
"""

from __future__ import annotations

import argparse
import tempfile

import jax
import jax.numpy as jnp
import numpy as np
from deep_runs import restore_deep, smoke_run

from robust_options import qlearning
from robust_options.qlearning import replay
from robust_options.qlearning.targets import greedy_value, td_target
from robust_options.robust import per_model_backups


def worst_model_shares(agent: qlearning.Agent, target_params, task: int, batch) -> np.ndarray:
    """Fraction of ``batch``'s transitions for which each model's backup is the lowest."""
    env, models = agent.envs[task], agent.uncertainty[task].params

    def next_value(s_next: jax.Array, params) -> jax.Array:
        q = agent.policy_q(target_params, task, agent.observe(task, s_next, params))
        return greedy_value(q)

    def backups(s: jax.Array, a: jax.Array) -> jax.Array:
        return per_model_backups(env, s, a, models, next_value, agent.config.gamma)

    worst = np.asarray(jnp.argmin(jax.vmap(backups)(batch.state, batch.action), axis=1))
    return np.bincount(worst, minlength=len(agent.uncertainty[task])) / len(worst)


def describe(run_dir: str, samples: int) -> None:
    """One line per (seed, task) of a saved deep run."""
    config, state, record = restore_deep(run_dir)
    agent = qlearning.make_dqn(config, config.uncertainty_sets()).agent
    print(f"{run_dir} ({record['algo']}, gamma {config.gamma})")
    for task, model_set in zip(agent.config.tasks, agent.uncertainty, strict=True):
        print(f"  {task} models: {model_set}")
    for seed in range(record["seeds"]):
        one = jax.tree.map(lambda x, seed=seed: x[seed], state)
        batch = replay.sample(one.buffer, jax.random.key(0), samples)
        for k, env in enumerate(agent.envs):
            b = jax.tree.map(lambda x, k=k: x[k], batch)
            q = np.asarray(
                agent.policy_q(one.params, k, agent.observe(k, b.state, agent.nominal(k)))
            )
            y = td_target(agent, one.target_params, k, b, one.hyperparams, one.params)
            target = float(y.mean())
            gap = np.abs(q.max(axis=-1) - q.min(axis=-1)).mean()
            shares = worst_model_shares(agent, one.target_params, k, b)
            print(
                f"  seed {seed} {env.name:8s} Q mean {q.mean():8.2f} range [{q.min():8.2f}, "
                f"{q.max():8.2f}]  action gap {gap:6.3f}  TD target mean {target:8.2f}  "
                f"worst model shares {np.round(shares, 2).tolist()}"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="*", help="deep run directories written by train.py")
    parser.add_argument("--samples", type=int, default=2000, help="transitions per task")
    parser.add_argument("--smoke", action="store_true", help="a tiny run of its own, 50 samples")
    args = parser.parse_args()
    if args.smoke:
        with tempfile.TemporaryDirectory() as tmp:
            describe(smoke_run(tmp), 50)
        return
    if not args.runs:
        parser.error("give run directories (or --smoke)")
    for run_dir in args.runs:
        describe(run_dir, args.samples)


if __name__ == "__main__":
    main()
