"""Replay buffer cost on the training loop's pattern: ours vs brax's UniformSamplingQueue.

Each step of the deep agents' loop inserts one transition per task (2 tasks) and samples
a batch per task (32 each: 64 in all). Both buffers store :class:`robust_options.dqn.
Transition` (physical state, action, reward, termination, next physical state) and
start full, the steady state of a long run. brax's queue is one queue per task, driven
through ``insert_internal`` / ``sample_internal`` (its ``insert`` / ``sample`` wrappers
keep a host-side size counter that cannot run inside ``lax.scan``).

Timing: a jitted ``lax.fori_loop`` of ``--steps`` insert+sample steps, repeated with the
two buffers interleaved; the median and minimum per step are reported.

    python benchmarks/replay_buffer.py
    python benchmarks/replay_buffer.py --capacity 1000 50000 200000
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
from brax.training.replay_buffers import UniformSamplingQueue

from robust_options import dqn, replay

TASKS = 2
PER_TASK = 32


def transitions(key: jax.Array, shape: tuple[int, ...]) -> dqn.Transition:
    """Random transitions with leading ``shape``."""
    k1, k2, k3 = jax.random.split(key, 3)
    return dqn.Transition(
        state=jax.random.normal(k1, (*shape, 4)),
        action=jax.random.randint(k2, shape, 0, 2),
        reward=jnp.ones(shape),
        terminated=jax.random.bernoulli(k3, 0.05, shape),
        next_state=jax.random.normal(k1, (*shape, 4)),
    )


def ours(capacity: int, steps: int) -> Callable[[], float]:
    example = jax.tree.map(lambda x: x[0, 0], transitions(jax.random.key(0), (1, 1)))
    buffer = replay.init(example, TASKS, capacity)
    buffer = buffer.replace(
        data=transitions(jax.random.key(1), (TASKS, capacity)),
        size=jnp.full((TASKS,), capacity, jnp.int32),
    )
    mask = jnp.ones((TASKS,), bool)

    @jax.jit
    def run(buffer: replay.ReplayBuffer, key: jax.Array) -> tuple[replay.ReplayBuffer, jax.Array]:
        def body(i, carry):
            buffer, total = carry
            k_item, k_sample = jax.random.split(jax.random.fold_in(key, i))
            buffer = replay.insert(buffer, transitions(k_item, (TASKS,)), mask)
            batch = replay.sample(buffer, k_sample, PER_TASK)
            return buffer, total + batch.reward.sum() + batch.state.sum()

        return jax.lax.fori_loop(0, steps, body, (buffer, jnp.float32(0)))

    return timer(run, buffer, steps)


def brax(capacity: int, steps: int) -> Callable[[], float]:
    example = jax.tree.map(lambda x: x[0], transitions(jax.random.key(0), (1,)))
    queue = UniformSamplingQueue(capacity, example, PER_TASK)
    states = []
    for k in range(TASKS):
        state = queue.init(jax.random.key(10 + k))
        states.append(queue.insert_internal(state, transitions(jax.random.key(k), (capacity,))))

    @jax.jit
    def run(states: list, key: jax.Array) -> tuple[list, jax.Array]:
        def body(i, carry):
            states, total = carry
            items = transitions(jax.random.fold_in(key, i), (TASKS,))
            new_states = []
            for k, state in enumerate(states):
                item = jax.tree.map(lambda x, k=k: x[k : k + 1], items)
                state, batch = queue.sample_internal(queue.insert_internal(state, item))
                new_states.append(state)
                total = total + batch.reward.sum() + batch.state.sum()
            return new_states, total

        return jax.lax.fori_loop(0, steps, body, (states, jnp.float32(0)))

    return timer(run, states, steps)


def timer(run: Callable, state: object, steps: int) -> Callable[[], float]:
    """Compiles ``run`` and returns a function timing one call, in seconds per step."""
    key = jax.random.key(2)
    jax.block_until_ready(run(state, key))

    def once() -> float:
        start = time.perf_counter()
        jax.block_until_ready(run(state, key))
        return (time.perf_counter() - start) / steps

    return once


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--capacity", type=int, nargs="+", default=[10_000, 50_000])
    parser.add_argument("--steps", type=int, default=2_000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; {TASKS} tasks x {PER_TASK}")
    for capacity in args.capacity:
        runs = {"ours": ours(capacity, args.steps), "brax": brax(capacity, args.steps)}
        times: dict[str, list[float]] = {name: [] for name in runs}
        for _ in range(args.repeats):
            for name, once in runs.items():
                times[name].append(once())
        med = {name: statistics.median(ts) for name, ts in times.items()}
        cells = [f"{n} {med[n] * 1e6:7.1f} us (min {min(times[n]) * 1e6:7.1f})" for n in runs]
        print(
            f"capacity {capacity:>7}: "
            + ", ".join(cells)
            + f"; brax/ours {med['brax'] / med['ours']:.1f}x"
        )


if __name__ == "__main__":
    main()
