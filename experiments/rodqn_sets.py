"""RO-DQN against different uncertainty sets: greedy returns over a few models per task.

The experiment behind docs/deep-agents.md's "What we tried for RO-DQN": the same RO-DQN
config trained against each of several sets (the paper's samples with or without the
nominal model, samples from a normal centred on the nominal instead of the range), then
every seed's greedy policy evaluated on 5 pole half-lengths and 5 link-1 masses.

    python experiments/rodqn_sets.py --set paper+nominal                 # 2 seeds, ~4 min
    python experiments/rodqn_sets.py --set paper --seeds 3
    python experiments/rodqn_sets.py --set paper+nominal --flag nominal_reward_termination=true
    python experiments/rodqn_sets.py --set paper+nominal --flag exploration_steps=50000
    python experiments/rodqn_sets.py --set upto:0.25    # nominal to a quarter of the range
    python experiments/rodqn_sets.py --smoke            # tiny budgets, seconds
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

import jax
import numpy as np

from robust_options import envs, qlearning
from robust_options.config import prepare_overrides
from robust_options.envs.sets import UncertaintySet, from_values, paper_set, sample
from robust_options.envs.tasks import TruncatedNormal
from robust_options.evaluate import evaluate_grid

# A normal centred on the nominal model (0.5 m, 1 kg) over the paper's range, a quarter
# range wide.
CENTRED = {
    name: TruncatedNormal(t.nominal, (t.range[1] - t.range[0]) / 4, *t.range)
    for name, t in envs.TASKS.items()
}
FIELDS = {name: t.field for name, t in envs.TASKS.items()}
# A few models of each task's paper grid (its ends included).
EVALUATION = {"CartPole": [0.5, 1.0, 2.0, 3.0, 5.0], "Acrobot": [1.0, 2.0, 3.0, 4.0, 5.5]}
# DQNConfig fields of --smoke: a run of seconds.
SMOKE = dict(max_steps=200, chunk_steps=100, learning_starts=50, buffer_size=200,
             batch_size=8, hidden_size=16, num_models=2)  # fmt: skip


def centred(task: str, num_models: int, seed: int, nominal_first: bool) -> UncertaintySet:
    """``num_models`` samples from :data:`CENTRED`, or the nominal model and one fewer."""
    nominal = envs.make(task).default_params
    field = FIELDS[task]
    if not nominal_first:
        return sample(nominal, {field: CENTRED[task]}, num_models, seed)
    sampled = sample(nominal, {field: CENTRED[task]}, num_models - 1, seed)
    values = [float(getattr(nominal, field)), *sampled.values[field]]
    return from_values(nominal, **{field: values})


def up_to(task: str, fraction: float, num_models: int = 6) -> UncertaintySet:
    """``num_models`` evenly spaced values from the nominal to ``fraction`` of the range.

    ``fraction=1`` spans the paper's whole range (0.5-5 m, 1-5 kg); smaller fractions
    give narrower sets, to see how wide a set RO-DQN still learns against.
    """
    low, high = envs.TASKS[task].range
    values = np.linspace(low, low + fraction * (high - low), num_models).tolist()
    return from_values(envs.make(task).default_params, **{FIELDS[task]: values})


# name -> (task, num_models, seed) -> set; num_models and seed are the config's
SETS: dict[str, Callable[[str, int, int], UncertaintySet]] = {
    "paper": lambda t, n, seed: paper_set(t, seed, n, include_nominal=False),
    "paper+nominal": lambda t, n, seed: paper_set(t, seed, n),
    "centred": lambda t, n, seed: centred(t, n, seed, nominal_first=False),
    "centred+nominal": lambda t, n, seed: centred(t, n, seed, nominal_first=True),
}


def make_set(name: str, task: str, num_models: int = 5, seed: int = 0) -> UncertaintySet:
    """The set called ``name`` (a key of :data:`SETS`, or ``upto:FRACTION``) for ``task``.

    ``num_models`` and ``seed`` are those of the sampled sets; ``upto`` sets hold
    ``num_models + 1`` evenly spaced values, as many as ``paper+nominal``.
    """
    if name.startswith("upto:"):
        fraction = float(name.removeprefix("upto:"))
        if not 0 < fraction <= 1:
            raise SystemExit(f"error: upto:FRACTION wants 0 < FRACTION <= 1, got {fraction}")
        return up_to(task, fraction, num_models + 1)
    if name not in SETS:
        raise SystemExit(f"error: --set {name!r} is not one of {sorted(SETS)} or upto:FRACTION")
    return SETS[name](task, num_models, seed)


def parse_flag(text: str) -> tuple[str, object]:
    """``name=value`` with ``value`` read as JSON (``true``, ``5e-4``, ``50000``, a list
    for a tuple field such as ``tasks``)."""
    name, _, value = text.partition("=")
    if not value:
        raise SystemExit(f"error: --flag wants name=value, got {text!r}")
    parsed = json.loads(value)
    return name, tuple(parsed) if isinstance(parsed, list) else parsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--set", default="paper+nominal", help=f"one of {sorted(SETS)} or upto:FRACTION"
    )
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--max-steps", type=int, default=150_000, help="env steps per task")
    parser.add_argument("--episodes", type=int, default=20, help="per evaluated model")
    parser.add_argument("--flag", action="append", default=[], help="DQNConfig field=value")
    parser.add_argument("--smoke", action="store_true", help="tiny budgets, 1 seed, 2 episodes")
    args = parser.parse_args()
    fields = {"algo": "rodqn", "max_steps": args.max_steps, "chunk_steps": args.max_steps // 10}
    if args.smoke:
        fields.update(SMOKE)
        args.seeds, args.episodes = 1, 2
    fields.update(parse_flag(f) for f in args.flag)
    config = qlearning.DQNConfig(**prepare_overrides(fields))  # plugins, Task=FILE.json sets
    sets = tuple(
        make_set(args.set, task, config.num_models, config.uncertainty_seed)
        for task in config.tasks
    )
    for u in sets:
        print(u)
    dqn = qlearning.make_dqn(config, sets)
    start = time.perf_counter()
    keys = jax.random.split(jax.random.key(0), args.seeds)
    runner, _ = jax.block_until_ready(jax.jit(jax.vmap(dqn.train))(keys))
    print(f"trained {args.seeds} seeds in {time.perf_counter() - start:.0f} s")
    for k, env in enumerate(dqn.agent.envs):
        field, values = FIELDS[env.name], EVALUATION[env.name]
        grid = from_values(dqn.agent.nominal(k), **{field: values}).params

        def returns(r: qlearning.RunnerState, env=env, k=k, grid=grid) -> jax.Array:
            policy = dqn.agent.greedy_policy(r.params, k)
            return evaluate_grid(env, policy, grid, jax.random.key(1), args.episodes)[0].mean(-1)

        table = np.asarray(jax.jit(jax.vmap(returns))(runner))
        print(f"{env.name}, greedy return per seed at {field} = {values}:")
        print(np.round(table, 1))


if __name__ == "__main__":
    main()
