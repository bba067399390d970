"""The oracle reference: Option-DQN trained *in* each setting of the paper's grids.

For grid point ``i``, one two-task Option-DQN acts and learns in CartPole with the grid's
``i``-th pole half-length and Acrobot with its ``i``-th link-1 mass (both grids have 10
points), then its greedy policy is scored in that setting. It is the best a non-robust
learner reaches there with the agents' budget: a reference for each setting, not an upper
bound. The acting model is a traced hyperparameter (``acting_model`` of
``--algo oracle``), so every setting and seed trains in one compiled call.

    python experiments/oracle.py --seeds 3 --out docs/oracle.json   # the committed table
    python experiments/oracle.py --settings 9 --seeds 2              # the heavy end only
    python experiments/oracle.py --smoke                             # tiny budgets, seconds
    python experiments/oracle.py --box Acrobot:link_mass_1=1~5,link_moi=0.5~2 --seeds 2 \
        --out oracle-box.json     # that task alone, at the box's centre and its 2^d corners

Writes a JSON table (per task: the grid, the return per setting and seed, and their mean
and standard deviation), read by ``eval_sweep.py --reference``; with ``--box``, the
points (``fields``, ``points``) in place of the grid (``--point`` adds others, e.g. an
audit's model of largest regret). ``experiments/reference_check.py`` scores a reference
run at a table's settings against it.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from robust_options import envs, qlearning
from robust_options.config import hyperparams_of
from robust_options.envs import specs
from robust_options.envs.sets import UncertaintySet, from_values
from robust_options.evaluate import evaluate_grid

# DQNConfig fields of --smoke: a run of seconds.
SMOKE = dict(max_steps=200, chunk_steps=100, learning_starts=50, buffer_size=200,
             batch_size=8, hidden_size=16)  # fmt: skip


def grid_sets(tasks: tuple[str, ...]) -> tuple[UncertaintySet, ...]:
    """Each task's paper grid as a set: model ``i`` is the grid's ``i``-th setting."""
    sizes = {len(envs.TASKS[t].grid) for t in tasks}
    if len(sizes) != 1:
        raise SystemExit(f"error: the tasks' grids differ in length ({sizes}); pair them first")
    return tuple(
        from_values(envs.make(t).default_params, **{envs.TASKS[t].field: envs.TASKS[t].grid})
        for t in tasks
    )


def box_points(spec: str, extra: list[str]) -> tuple[str, UncertaintySet]:
    """A box's task and, as a set, its centre, its ``2^d`` corners, then the ``extra``
    points (``"field=value,..."``, every field of the box, each inside it)."""
    task, made = specs.box_from_spec(spec)
    unit = [np.full(made.dims, 0.5), *itertools.product([0.0, 1.0], repeat=made.dims)]
    values = [made.values_at_unit(np.asarray(unit))]
    for point in extra:
        given = dict(part.split("=", 1) for part in point.split(","))
        if sorted(given) != sorted(made.fields):
            raise SystemExit(f"error: --point {point!r} must give each of {list(made.fields)}")
        value = np.array([float(given[f]) for f in made.fields])
        if np.any(made.to_unit(value) < 0) or np.any(made.to_unit(value) > 1):
            raise SystemExit(f"error: --point {point!r} lies outside the box {spec!r}")
        values.append(value[None])
    values = np.concatenate(values)
    provenance = {"kind": "oracle-points", "box": spec}
    return task, UncertaintySet(made.nominal, dict(zip(made.fields, values.T, strict=True)),
                                provenance)  # fmt: skip


def parse_settings(text: str | None, size: int) -> list[int]:
    """``"0,4,9"`` as grid indices (default: all), each checked against the grid's size."""
    if text is None:
        return list(range(size))
    try:
        picked = [int(x) for x in text.split(",")]
    except ValueError:
        raise SystemExit(f"error: --settings wants comma-separated indices, got {text!r}") from None
    bad = [i for i in picked if not 0 <= i < size]
    if bad or len(set(picked)) != len(picked):
        raise SystemExit(f"error: --settings {text!r}: indices must be distinct, in 0..{size - 1}")
    return picked


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--settings", default=None, help="grid indices, e.g. 0,9 (default: all)")
    parser.add_argument("--max-steps", type=int, default=150_000, help="env steps per task")
    parser.add_argument("--episodes", type=int, default=100, help="greedy episodes per setting")
    parser.add_argument("--out", default="oracle.json", help="the JSON table written")
    parser.add_argument("--smoke", action="store_true", help="tiny budgets, 1 seed, 2 episodes")
    parser.add_argument(
        "--box", default=None, help="a task's box: oracles at its centre and corners instead"
    )
    parser.add_argument(
        "--point", action="append", default=[], help="with --box, another point: 'f=v,...'"
    )
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.episodes < 1:
        raise SystemExit(
            f"error: --seeds and --episodes must be >= 1, got {args.seeds}, {args.episodes}"
        )
    if os.path.exists(args.out):
        raise SystemExit(f"error: {args.out} exists; remove it or give another --out")
    if args.point and not args.box:
        raise SystemExit("error: --point adds a point to a --box; give the box")
    fields = {"algo": "oracle", "max_steps": args.max_steps, "chunk_steps": args.max_steps // 10}
    if args.smoke:
        fields.update(SMOKE)
        args.seeds, args.episodes = 1, 2
    if args.box:
        task, points = box_points(args.box, args.point)
        fields["tasks"], sets = (task,), (points,)
    config = qlearning.DQNConfig(**fields)
    sets = sets if args.box else grid_sets(config.tasks)
    settings = parse_settings(args.settings, len(sets[0]))
    dqn = qlearning.make_dqn(config, sets)
    runs = [(i, s) for i in settings for s in range(args.seeds)]
    configs = [qlearning.DQNConfig(**{**fields, "acting_model": i}) for i, _ in runs]
    hyperparams = jax.tree.map(lambda *x: jnp.stack(x), *map(hyperparams_of, configs))
    keys = jnp.stack([jax.random.key(s) for _, s in runs])
    print(f"oracle: {len(settings)} settings x {args.seeds} seeds = {len(runs)} runs in one call")
    start = time.perf_counter()
    runner = jax.jit(jax.vmap(dqn.init))(keys, hyperparams)
    chunk = jax.jit(jax.vmap(dqn.run_chunk))
    for n in range(config.num_chunks):
        runner, metrics = chunk(runner)
        recent = np.asarray(metrics["episode_return"])  # (runs, tasks)
        shown = ", ".join(f"{t} {np.nanmean(recent[:, k]):.1f}" for k, t in enumerate(config.tasks))
        print(f"[chunk {n + 1}/{config.num_chunks}] mean recent return {shown} "
              f"({time.perf_counter() - start:.0f} s)", flush=True)  # fmt: skip
    table = {"algo": "oracle", "seeds": args.seeds, "episodes": args.episodes,
             "max_steps": config.max_steps, "tasks": {}}  # fmt: skip
    for k, task in enumerate(config.tasks):
        spec = envs.TASKS[task]
        grid = sets[k].params

        def score(r: qlearning.RunnerState, index: jax.Array, k: int = k, grid=grid) -> jax.Array:
            policy = dqn.agent.greedy_policy(r.params, k)
            setting = jax.tree.map(lambda x: x[index][None], grid)
            returns, _ = evaluate_grid(
                dqn.agent.envs[k], policy, setting, jax.random.key(0), args.episodes
            )
            return returns.mean()

        index = jnp.array([i for i, _ in runs])
        got = np.asarray(jax.jit(jax.vmap(score))(runner, index), np.float64)
        got = got.reshape(len(settings), args.seeds)
        if args.box:
            names = list(sets[k].values)
            points = [[float(sets[k].values[f][i]) for f in names] for i in settings]
            where = {"box": args.box, "fields": names, "points": points}
            labels = [",".join(f"{v:.4g}" for v in p) for p in where["points"]]
        else:
            where = {"field": spec.field, "values": [spec.grid[i] for i in settings]}
            labels = [f"{spec.grid[i]:g}" for i in settings]
        table["tasks"][task] = {
            **where,
            "per_seed": got.round(2).tolist(),
            "mean": got.mean(1).round(2).tolist(),
            "std": got.std(1).round(2).tolist(),
        }
        shown = ", ".join(f"{label} {m:.1f}" for label, m in zip(labels, got.mean(1), strict=True))
        print(f"{task}: {shown}")
    with open(args.out, "w") as f:
        json.dump(table, f, indent=2)
    print(f"done in {time.perf_counter() - start:.0f} s; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
