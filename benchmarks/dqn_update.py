"""Cost of one jitted DQN update: Option-DQN vs RO-DQN (5 models), and their ratio.

The update is :meth:`robust_options.dqn.DQN.update`, the function training runs: the
Huber TD loss of both tasks' heads, its gradient, global-norm clipping and Adam. The
batch is ``--batch`` transitions in total (half CartPole, half Acrobot, physical states
drawn from each task's reset distribution widened by 20x, random actions). RO-DQN's
target steps every transition through each of the 5 models of its task's uncertainty set
and evaluates the target network on every outcome, about twice the FLOPs of the nominal
target; the issue's target is a ratio of at most 1.7.

Each timing is a jitted ``lax.fori_loop`` of ``--inner`` updates (the training loop's
pattern: no per-update dispatch), repeated ``--repeats`` times; the median per update is
reported. Compilation is excluded.

    python benchmarks/dqn_update.py
    python benchmarks/dqn_update.py --batch 128 --repeats 5
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import jax.numpy as jnp

from robust_options import dqn

ALGOS = ("odqn", "rodqn")


def random_batch(trainer: dqn.DQN, key: jax.Array, per_task: int) -> dqn.Transition:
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
        items.append(dqn.Transition(s, a, reward, terminated, s_next))
    return jax.tree.map(lambda *xs: jnp.stack(xs), *items)


def time_update(algo: str, batch_size: int, inner: int, repeats: int) -> float:
    """Median seconds per update of ``algo``."""
    trainer = dqn.make_train(dqn.DQNConfig(algo=algo, batch_size=batch_size))
    runner = trainer.init(jax.random.key(0))
    batch = random_batch(trainer, jax.random.key(1), batch_size // trainer.num_tasks)

    @jax.jit
    def many(params, opt_state):
        def body(_, carry):
            params, opt_state, total = carry
            params, opt_state, loss = trainer.update(params, runner.target_params, opt_state, batch)
            return params, opt_state, total + loss

        return jax.lax.fori_loop(0, inner, body, (params, opt_state, jnp.float32(0)))

    jax.block_until_ready(many(runner.params, runner.opt_state))  # compile and warm up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(many(runner.params, runner.opt_state))
        times.append((time.perf_counter() - start) / inner)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=64, help="transitions per update, total")
    parser.add_argument("--inner", type=int, default=200, help="updates per timed call")
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; batch {args.batch}")
    cost = {algo: time_update(algo, args.batch, args.inner, args.repeats) for algo in ALGOS}
    for algo, seconds in cost.items():
        print(f"{algo:>6}: {seconds * 1e6:8.1f} us per update")
    ratio = cost["rodqn"] / cost["odqn"]
    print(f"ratio rodqn / odqn: {ratio:.2f} (target <= 1.7: {'ok' if ratio <= 1.7 else 'MISSED'})")


if __name__ == "__main__":
    main()
