"""Cost of one jitted DQN update: Option-DQN vs RO-DQN, and their ratio.

The update is :meth:`robust_options.deep.DQN.update`, the function training runs: the
Huber TD loss of both tasks' heads, its gradient, global-norm clipping and Adam. The
batch is ``--batch`` transitions in total (half CartPole, half Acrobot, physical states
drawn from each task's reset distribution widened by 20x, random actions). RO-DQN's
target steps every transition through each model of its task's uncertainty set (the
nominal model and ``--num-models`` samples: 6 by default, 5 with ``--num-models 4``) and
evaluates the target network on every outcome, about twice the FLOPs of the nominal
target; the issue's target is a ratio of at most 1.7 with 5 models.

Each timing is a jitted ``lax.fori_loop`` of ``--inner`` updates (the training loop's
pattern: no per-update dispatch) cycling through 16 distinct batches, repeated
``--repeats`` times with the two algorithms interleaved (so load from other processes
hits both); the median and minimum per update and the median ratio of the interleaved
pairs are reported. Compilation is excluded.

    python benchmarks/dqn_update.py
    python benchmarks/dqn_update.py --num-models 4      # 5 models: the issue's target
    python benchmarks/dqn_update.py --batch 128 --repeats 5
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp

from robust_options import deep

ALGOS = ("odqn", "rodqn")
BANK = 16  # distinct batches cycled through, so no update is loop-invariant


def random_batch(trainer: deep.DQN, key: jax.Array, per_task: int) -> deep.Transition:
    """Plausible transitions of every task, stacked on a leading task axis."""
    items = []
    for k, env in enumerate(trainer.envs):
        nominal = trainer.nominal(k)
        keys = jax.random.split(jax.random.fold_in(key, k), per_task)
        s = jax.vmap(lambda kk, p=nominal, e=env: 20.0 * e.sample_initial(kk, p))(keys)
        a = jax.random.randint(jax.random.fold_in(key, 100 + k), (per_task,), 0, 2)
        s_next = jax.vmap(lambda s, a, p=nominal, e=env: e.transition(s, a, p))(s, a)
        terminated = jax.vmap(lambda x, p=nominal, e=env: e.is_terminal(x, p))(s_next)
        reward = jax.vmap(lambda x, d, p=nominal, e=env: e.reward(x, d, p))(s_next, terminated)
        items.append(deep.Transition(s, a, reward, terminated, s_next))
    return jax.tree.map(lambda *xs: jnp.stack(xs), *items)


def compiled_updates(
    algo: str, batch_size: int, inner: int, num_models: int
) -> Callable[[], float]:
    """A function that runs ``inner`` updates of ``algo`` and returns seconds per update."""
    config = deep.DQNConfig(algo=algo, batch_size=batch_size, num_models=num_models)
    trainer = deep.make_train(config, config.uncertainty_sets())
    runner = trainer.init(jax.random.key(0))
    keys = jax.random.split(jax.random.key(1), BANK)
    bank = jax.vmap(lambda k: random_batch(trainer, k, batch_size // trainer.num_tasks))(keys)

    @jax.jit
    def many(params, opt_state):
        def body(i, carry):
            params, opt_state, total = carry
            batch = jax.tree.map(lambda x: x[i % BANK], bank)
            params, opt_state, loss = trainer.update(params, runner.target_params, opt_state, batch)
            return params, opt_state, total + loss

        return jax.lax.fori_loop(0, inner, body, (params, opt_state, jnp.float32(0)))

    def run() -> float:
        start = time.perf_counter()
        jax.block_until_ready(many(runner.params, runner.opt_state))
        return (time.perf_counter() - start) / inner

    run()  # compile and warm up
    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=64, help="transitions per update, total")
    parser.add_argument("--inner", type=int, default=200, help="updates per timed call")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument(
        "--num-models", type=int, default=5, help="sampled models per set (+ the nominal)"
    )
    args = parser.parse_args()
    print(
        f"jax {jax.__version__} on {jax.devices()[0].platform}; batch {args.batch}; "
        f"{args.num_models + 1} models per set"
    )
    runs = {algo: compiled_updates(algo, args.batch, args.inner, args.num_models) for algo in ALGOS}
    times: dict[str, list[float]] = {algo: [] for algo in ALGOS}
    for _ in range(args.repeats):  # interleaved, so load from other processes hits both
        for algo, run in runs.items():
            times[algo].append(run())
    for algo, ts in times.items():
        print(
            f"{algo:>6}: median {statistics.median(ts) * 1e6:7.1f} us, min {min(ts) * 1e6:7.1f} us"
        )
    ratios = [r / o for r, o in zip(times["rodqn"], times["odqn"], strict=True)]
    ratio = statistics.median(ratios)
    verdict = "ok" if ratio <= 1.7 else "MISSED"
    print(
        f"ratio rodqn / odqn (median of interleaved pairs): {ratio:.2f} (target <= 1.7: {verdict})"
    )


if __name__ == "__main__":
    main()
