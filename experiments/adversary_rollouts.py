"""How a saved deep policy fares when nature switches model at every step.

RO-DQN's robust target lets nature pick, for every ``(s, a)``, the model of the set with
the lowest backup (a per-step, rectangular adversary). This rolls out a saved run's
greedy policy in each task while nature, at every step, uses:

- ``fixed <m>``: model ``m`` of the set for the whole episode (model 0 is the nominal
  model, which training acts in, for ``paper_set`` and the ``upto`` sets; the worst of
  these rows is the non-rectangular, episode-fixed worst case);
- ``random``: a model drawn uniformly at every step;
- ``value``: the model minimising ``r_p + gamma (1 - terminated_p) max_a Q(s'_p, a)``
  under the run's own online network: the robust min's choice (which uses the target
  network, a Polyak average that trails the online one, and each model's own reward and
  termination).

If a policy still reaches Acrobot's goal under ``value``, the per-step robust value is not
``-1 / (1 - gamma)`` everywhere, and RO-DQN's flat Q (experiments/q_diagnostics.py) is a
learning artefact rather than the true robust value.

    python experiments/adversary_rollouts.py reproduction/runs/odqn [--episodes 50]
    python experiments/adversary_rollouts.py reproduction/runs/odqn --set upto:0.1

``--set`` gives nature another set than the run's own (any set of
experiments/rodqn_sets.py), to see how wide a set the per-step adversary needs.
``--smoke`` trains a tiny run in a temporary directory and describes it.
"""

from __future__ import annotations

import argparse
import functools
import tempfile
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from deep_runs import restore_deep, smoke_run
from rodqn_sets import make_set

from robust_options import qlearning
from robust_options.qlearning.targets import greedy_value
from robust_options.robust import per_model_backups

# chooser(params, key, state, action) -> index of the model nature uses for this step
Chooser = Callable[[Any, jax.Array, jax.Array, jax.Array], jax.Array]


def rollout(
    agent: qlearning.Agent, task: int, choose: Chooser, params, key: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Undiscounted return of one greedy episode with nature's model chosen by ``choose``,
    and whether it terminated before the time limit (Acrobot: reached the goal)."""
    env, models = agent.envs[task], agent.uncertainty[task].params
    nominal = agent.nominal(task)
    reset_key, nature_key = jax.random.split(key)
    s = env.sample_initial(reset_key, nominal)
    horizon = int(nominal.max_steps_in_episode)

    def body(t, carry):
        s, ret, done = carry
        obs = agent.observe(task, s, nominal)
        a = jnp.argmax(agent.policy_q(params, task, obs))
        m = choose(params, jax.random.fold_in(nature_key, t), s, a)
        p = jax.tree.map(lambda x: x[m], models)
        s_next = env.transition(s, a, p)
        terminated = env.is_terminal(s_next, p)
        ret = ret + jnp.where(done, 0.0, env.reward(s_next, terminated, p))
        return jnp.where(done, s, s_next), ret, done | terminated

    _, ret, done = jax.lax.fori_loop(0, horizon, body, (s, jnp.zeros(()), jnp.zeros((), bool)))
    return ret, done


def mean_returns(
    agent: qlearning.Agent, task: int, choose: Chooser, params, keys: jax.Array
) -> tuple[np.ndarray, np.ndarray]:
    """Mean :func:`rollout` return and terminated fraction per seed (``params`` have a
    leading seed axis), one compiled call for every seed and episode."""
    per_seed = jax.vmap(functools.partial(rollout, agent, task, choose), in_axes=(None, 0))
    returns, ended = jax.jit(jax.vmap(per_seed, in_axes=(0, None)))(params, keys)
    return np.asarray(returns, np.float64).mean(axis=1), np.asarray(ended).mean(axis=1)


def choosers(agent: qlearning.Agent, task: int) -> dict[str, Chooser]:
    """Nature's strategies (see the module docstring)."""
    env, model_set = agent.envs[task], agent.uncertainty[task]
    n = len(model_set)

    def value(params, key, s, a):
        def next_value(s_next, p):  # the online network's max_a Q(s'_p, a)
            return greedy_value(agent.policy_q(params, task, agent.observe(task, s_next, p)))

        backups = per_model_backups(env, s, a, model_set.params, next_value, agent.config.gamma)
        return jnp.argmin(backups)

    out: dict[str, Chooser] = {
        f"fixed {m}": (lambda params, k, s, a, m=m: jnp.int32(m)) for m in range(n)
    }
    out["random"] = lambda params, k, s, a: jax.random.randint(k, (), 0, n)
    out["value"] = value
    return out


def describe(run_dir: str, episodes: int, set_name: str | None) -> None:
    config, state, record = restore_deep(run_dir)
    if set_name is None:
        sets = config.uncertainty_sets()
    else:
        sets = [make_set(set_name, t) for t in config.tasks]
    agent = qlearning.make_dqn(config, sets).agent
    print(f"{run_dir} ({record['algo']}), greedy, {episodes} episodes per row")
    keys = jax.random.split(jax.random.key(1), episodes)
    for k, model_set in enumerate(agent.uncertainty):
        print(f"  {agent.envs[k].name}: models {model_set}")
        for name, choose in choosers(agent, k).items():
            per_seed, ended = mean_returns(agent, k, choose, state.params, keys)
            print(
                f"    {name:8s} mean over seeds {np.mean(per_seed):8.1f}  per seed "
                f"{np.round(per_seed, 1).tolist()}  terminated early in "
                f"{100 * np.mean(ended):.0f}% of episodes"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="*", help="deep run directories written by train.py")
    parser.add_argument("--episodes", type=int, default=50, help="episodes per row and seed")
    parser.add_argument("--set", default=None, help="nature's set (default: the run's own)")
    parser.add_argument("--smoke", action="store_true", help="a tiny run of its own, 2 episodes")
    args = parser.parse_args()
    if args.smoke:
        with tempfile.TemporaryDirectory() as tmp:
            describe(smoke_run(tmp), 2, args.set)
        return
    if not args.runs:
        parser.error("give run directories (or --smoke)")
    for run_dir in args.runs:
        describe(run_dir, args.episodes, args.set)


if __name__ == "__main__":
    main()
