"""Cost of deep ROPI's robust critic against PPO's: one actor-critic iteration, same run.

An iteration (:meth:`robust_options.actor_critic.PPO.iteration`) is what training repeats:
every task's rollout, the critic's backups and GAE, and the epochs of minibatch updates.
``ppo``'s backup is the transition stepped; ``deep-ropi``'s steps every transition through
each model of its task's set (the nominal model and ``--num-models`` samples: 6 models by
default) and evaluates the critic on every outcome (:func:`~robust_options.actor_critic.
losses.robust_backups`); ``deep-ropi-cvar`` and ``epopt`` are shown beside them. The
paper's two tasks, the family's defaults (8 environments x 125 steps per task, 4 epochs of
4 minibatches).

Each timing is a jitted scan of ``--inner`` iterations (no per-iteration dispatch),
repeated ``--repeats`` times with the variants interleaved (load from other processes
hits all); medians per iteration and the median ratio of interleaved pairs to ``ppo``'s
are printed. Compilation is excluded.

    python benchmarks/ac_update.py
    python benchmarks/ac_update.py --repeats 7 --num-models 5
    python benchmarks/ac_update.py --smoke    # one tiny iteration of each
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax

from robust_options.actor_critic import ACConfig, make_ppo
from robust_options.config import hyperparams_of

VARIANTS = ("ppo", "deep-ropi", "deep-ropi-cvar", "epopt")


SMOKE = dict(num_envs=2, num_steps=16, num_epochs=1, num_minibatches=2, hidden_size=8)


def timed(algo: str, num_models: int, inner: int, **changes):
    """A function that times ``inner`` iterations of ``algo`` (seconds per iteration)."""
    config = ACConfig(algo=algo, num_models=num_models, **changes)
    ppo = make_ppo(config, config.uncertainty_sets())
    state = jax.jit(ppo.init)(jax.random.key(0), hyperparams_of(config))
    many = jax.jit(lambda s: jax.lax.scan(ppo.iteration, s, None, inner)[0])  # the whole state
    many.lower(state).compile()
    jax.block_until_ready(many(state))

    def run() -> float:
        tic = time.perf_counter()
        jax.block_until_ready(many(state))
        return (time.perf_counter() - tic) / inner

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-models", type=int, default=5, help="sampled models (+ nominal)")
    parser.add_argument("--inner", type=int, default=5, help="iterations per timing")
    parser.add_argument("--repeats", type=int, default=5, help="interleaved repetitions")
    parser.add_argument("--smoke", action="store_true", help="a tiny iteration, to check it runs")
    args = parser.parse_args()
    changes = SMOKE if args.smoke else {}
    if args.smoke:
        args.inner, args.repeats = 1, 1
    runs = {algo: timed(algo, args.num_models, args.inner, **changes) for algo in VARIANTS}
    times = {algo: [] for algo in VARIANTS}
    for _ in range(args.repeats):
        for algo in VARIANTS:
            times[algo].append(runs[algo]())
    steps = ACConfig(**changes).steps_per_iteration * 2  # both tasks
    print(f"{args.num_models + 1} models per set; {steps} env steps per iteration; "
          f"median of {args.repeats} interleaved repeats of {args.inner} iterations")  # fmt: skip
    for algo in VARIANTS:
        ts = times[algo]
        ratio = statistics.median(a / b for a, b in zip(ts, times["ppo"], strict=True))
        print(f"{algo:>15}: {statistics.median(ts) * 1e3:7.1f} ms per iteration "
              f"({steps / statistics.median(ts):8,.0f} env steps/s), {ratio:.2f}x ppo")  # fmt: skip


if __name__ == "__main__":
    main()
