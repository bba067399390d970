"""The worst-model audit (``eval_sweep.py --attack``) against random and dense-grid search.

For one saved run (every seed) and, per task it learned, one 4-D box and the paper's 1-D
range, three measurements:

- **time**: ``robust_options.audit.audit_run`` with the default budget, end to end
  (compilation included, ``jax.clear_caches()`` first), then ``--repeats - 1`` more times
  warm; the first and the median of the rest are printed.
- **random**: ``--random`` models drawn uniformly from the 4-D box (10^4 by default, more
  than ten times the audit's budget), each scored on ``--random-episodes`` episodes of the
  audit's search key (16 by default: 10^4 models x 32 episodes would take the
  shared 2-core machine 30 min per task); the worst per seed, and that model's return on
  the audit's fresh episodes with a 95% interval, beside the audit's. The fresh returns
  are the fair comparison: each search's own score is biased low by its selection.
- **dense**: on the paper's 1-D range, a 100-point grid scored on the search's episodes,
  its worst model measured on the fresh episodes (as the audit's is, the same episodes:
  the difference is paired), and the grid's minimum over the fresh episodes themselves
  (selected on them: biased low).

Per seed: the audit's worst against random's and dense's (lower is a worse model found);
and the evaluations each used, the audit's counting its search and its shortlist's
validation, in models and in episodes.

    python benchmarks/audit.py RUN                  # e.g. a 5-seed dr-worst run
    python benchmarks/audit.py RUN --random 2000 --repeats 1
    python benchmarks/audit.py --smoke              # fresh networks, tiny budgets: it runs
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from robust_options import algorithms, audit, stats
from robust_options.envs import uncertainty

# One 4-D box per task: four fields of the dynamics each (Acrobot's link_length_2 is not in
# its dynamics, as gymnasium's, so the moment of inertia is the fourth).
BOXES = {
    "CartPole": "CartPole:length=0.5:5,masspole=0.05:0.5,masscart=0.5:2,force_mag=5:15",
    "Acrobot": "Acrobot:link_mass_1=1:5,link_mass_2=0.5:2,link_length_1=0.5:1.5,link_moi=0.5:2",
}
# --smoke: two fresh (untrained) seeds of a small CartPole network.
SMOKE_CONFIG = {"tasks": ("CartPole",), "hidden_size": 16, "buffer_size": 200,
                "batch_size": 8, "learning_starts": 50}  # fmt: skip


def load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min), {five:.2f} (5 min), {os.cpu_count()} CPUs"


def box_of(spec: str, built: Any) -> tuple[str, uncertainty.Box]:
    task, b = uncertainty.box_from_spec(spec)
    return task, uncertainty.Box(
        built.trainer.uncertainty[task].nominal, b.fields, b.lows, b.highs, b.provenance
    )


def scored(built: Any, state: Any, task: str, box: uncertainty.Box, values: np.ndarray,
           episodes: int, key: jax.Array, batch: int = 128) -> np.ndarray:  # fmt: skip
    """``(seeds, n)`` mean returns of the same ``n`` models for every seed, in batches."""
    f = audit.returns_fn(built, task, box, episodes)
    seeds = jax.tree.leaves(state)[0].shape[0]
    out = []
    for start in range(0, len(values), batch):
        idx = np.minimum(np.arange(start, start + batch), len(values) - 1)
        chunk = jnp.asarray(np.tile(values[idx], (seeds, 1, 1)))
        out.append(np.asarray(f(state, chunk, key)).mean(axis=2)[:, : len(values) - start])
    return np.concatenate(out, axis=1)


def fresh_of(built: Any, state: Any, task: str, box: uncertainty.Box, worst: np.ndarray,
             episodes: int, key: jax.Array) -> list[tuple[float, float, float]]:  # fmt: skip
    """Per seed, ``(mean, ci_low, ci_high)`` of its own model ``worst[seed]`` on fresh keys."""
    f = audit.returns_fn(built, task, box, episodes)
    r = np.asarray(f(state, jnp.asarray(worst[:, None]), key))[:, 0]
    return [(float(x.mean()), *stats.bootstrap_ci(x, np.mean)) for x in r]


def timed_audits(built: Any, state: Any, task: str, box: uncertainty.Box, args: Any) -> Any:
    jax.clear_caches()
    times, result = [], None
    for i in range(args.repeats):
        tic = time.perf_counter()
        result = audit.audit_run(
            built, state, task, box, budget=args.budget, fresh_episodes=args.fresh_episodes,
            log=(lambda line: print(f"  {line}", flush=True)) if i == 0 else None,
        )  # fmt: skip
        times.append(time.perf_counter() - tic)
        print(f"  audit {i + 1}/{args.repeats}: {times[-1]:.1f} s ({load()})", flush=True)
    warm = statistics.median(times[1:]) if len(times) > 1 else float("nan")
    print(f"  time: first (compile included) {times[0]:.1f} s, median of the rest {warm:.1f} s")
    return result


def random_comparison(built: Any, state: Any, task: str, box: uncertainty.Box, result: Any,
                      args: Any) -> None:  # fmt: skip
    keys = audit.audit_keys(0)
    u = np.asarray(jax.random.uniform(jax.random.key(12345), (args.random, box.dims)))
    values = box.lows + u * (box.highs - box.lows)
    tic = time.perf_counter()
    scores = scored(built, state, task, box, values, args.random_episodes, keys.search)
    print(f"  random: {args.random} models per seed in {time.perf_counter() - tic:.1f} s")
    worst = values[np.argmin(scores, axis=1)]
    fresh = fresh_of(built, state, task, box, worst, args.fresh_episodes, keys.fresh)
    # The audit's cost: its search and its shortlist's validation (the grid is a comparison).
    models = result.budget + result.shortlist
    episodes = result.budget * result.search_episodes + result.shortlist * result.fresh_episodes
    print(f"  evaluations per seed, audit / random: models {models} / {args.random} = "
          f"{models / args.random:.3f}, episodes {episodes} / {args.random * args.random_episodes}"
          f" = {episodes / (args.random * args.random_episodes):.3f}")  # fmt: skip
    print(f"  seed | audit search ({result.search_episodes} ep.) | audit validation "
          f"({result.fresh_episodes} ep.) | random search ({args.random_episodes} ep.) | audit "
          f"fresh [95% CI] | random fresh [95% CI] | grid fresh | audit as bad (fresh, or in "
          f"its CI)")  # fmt: skip
    for s, a in enumerate(result.seeds):
        r = fresh[s]
        print(f"  {s} | {a.search_return:.2f} | {a.validation_return:.2f} | {scores[s].min():.2f}"
              f" | {a.fresh_return:.2f} [{a.fresh_ci[0]:.2f}, {a.fresh_ci[1]:.2f}] | {r[0]:.2f} "
              f"[{r[1]:.2f}, {r[2]:.2f}] | {a.grid_fresh_return:.2f} ({result.grid_points}^"
              f"{box.dims}) | {a.fresh_ci[0] <= r[0]}")  # fmt: skip
        print(
            f"      audit worst {a.worst}; random worst "
            f"{dict(zip(box.fields, np.round(worst[s], 4).tolist(), strict=True))}"
        )
    beaten = [a.fresh_ci[0] <= fresh[s][0] for s, a in enumerate(result.seeds)]
    print(f"  audit as bad as random (fresh, or within its CI): {sum(beaten)}/{len(beaten)} seeds")


def dense_comparison(built: Any, state: Any, task: str, args: Any) -> None:
    box = box_of(f"{task}:" + ",".join(
        f"{f}={lo}:{hi}" for f, (lo, hi) in uncertainty.paper_box(task).bounds.items()
    ), built)[1]  # fmt: skip
    result = audit.audit_run(built, state, task, box, budget=args.budget,
                             fresh_episodes=args.fresh_episodes)  # fmt: skip
    keys = audit.audit_keys(0)
    dense = np.linspace(*box.bounds[box.fields[0]], 100)[:, None]
    on_search = scored(built, state, task, box, dense, audit.SEARCH_EPISODES, keys.search)
    on_fresh = scored(built, state, task, box, dense, args.fresh_episodes, keys.fresh)
    picked = dense[np.argmin(on_search, axis=1)]
    both = np.stack([[list(a.worst.values()) for a in result.seeds], picked], axis=1)
    fresh = np.asarray(
        audit.returns_fn(built, task, box, args.fresh_episodes)(state, both, keys.fresh)
    )  # (seeds, [audit, dense], episodes): the same episodes, paired
    print(
        f"  1-D {box}: seed | audit fresh [95% CI] (model) | dense worst picked on the search "
        "episodes, fresh [95% CI] (model) | paired difference audit - dense [95% CI] | dense "
        "min over the fresh episodes | audit CI reaches dense, audit in dense CI or below, "
        "difference CI reaches 0, audit CI reaches the fresh min"
    )
    for s, a in enumerate(result.seeds):
        d_mean, d_ci = fresh[s, 1].mean(), stats.bootstrap_ci(fresh[s, 1], np.mean)
        diff = fresh[s, 0] - fresh[s, 1]
        diff_ci = stats.bootstrap_ci(diff, np.mean)
        ok = (a.fresh_ci[0] <= d_mean, a.fresh_return <= d_ci[1], diff_ci[0] <= 0,
              a.fresh_ci[0] <= on_fresh[s].min())  # fmt: skip
        print(f"  {s} | {a.fresh_return:.2f} [{a.fresh_ci[0]:.2f}, {a.fresh_ci[1]:.2f}] "
              f"({a.worst[box.fields[0]]:.4f}) | {d_mean:.2f} [{d_ci[0]:.2f}, {d_ci[1]:.2f}] "
              f"({picked[s, 0]:.4f}) | {diff.mean():.2f} [{diff_ci[0]:.2f}, {diff_ci[1]:.2f}] | "
              f"{on_fresh[s].min():.2f} | {', '.join(map(str, ok))}")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("run", nargs="?", help="a run directory written by train.py")
    parser.add_argument("--budget", type=int, default=audit.DEFAULT_BUDGET)
    parser.add_argument("--random", type=int, default=10_000, help="random models per seed")
    parser.add_argument(
        "--random-episodes", type=int, default=16, help="search episodes per random model"
    )
    parser.add_argument("--fresh-episodes", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3, help="timed audits per box")
    parser.add_argument("--tasks", nargs="*", default=None, help="default: the run's")
    parser.add_argument("--smoke", action="store_true", help="fresh networks, tiny budgets")
    args = parser.parse_args(argv)
    for name in ("budget", "random", "random_episodes", "fresh_episodes", "repeats"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.smoke:
        built = algorithms.build("dqn", SMOKE_CONFIG)
        state = jax.jit(jax.vmap(built.trainer.init))(jax.random.split(jax.random.key(0), 2))
        record = {"algo": "dqn (fresh, --smoke)"}
        args.run, args.budget, args.random, args.fresh_episodes, args.repeats = (
            "--smoke",
            40,
            64,
            4,
            2,
        )
    elif not args.run:
        parser.error("give a run directory (or --smoke)")
    else:
        built, state, record = algorithms.restore(args.run)
    seeds = jax.tree.leaves(state)[0].shape[0]
    print(
        f"{args.run}: {record['algo']}, {seeds} seeds; budget {args.budget} per seed; "
        f"jax {jax.__version__}, {jax.devices()[0].platform}; {load()}"
    )
    for task in args.tasks or built.trainer.tasks:
        task, box = box_of(BOXES[task], built)
        print(f"{task} {box}", flush=True)
        result = timed_audits(built, state, task, box, args)
        random_comparison(built, state, task, box, result, args)
        dense_comparison(built, state, task, args)
        print(f"  ({load()})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
