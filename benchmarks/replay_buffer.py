"""Replay buffer cost on the training loop's pattern: ours vs flashbax's and brax's.

Each step of the deep agents' loop inserts ``--num-envs`` transitions per task (2 tasks;
one by default) into that task's ring buffer, then samples a batch per task (32 each: 64
in all) uniformly. Every library stores the same transition pytree (physical state
float32[``--state-dim``], int32 action, float32 reward, bool termination, next physical
state) and starts full, the steady state of a long run:

- ``ours``: ``replay.extend`` (all tasks writing) and ``replay.sample``, one buffer with a
  leading task axis, as the loop calls them;
- ``flashbax``: ``fbx.make_item_buffer`` (uniform sampling of single stored items; its
  ``make_flat_buffer`` instead pairs consecutive time steps into transitions), one buffer
  per task, ``add`` / ``sample`` vmapped over the tasks, ``add_batches=True`` so that each
  task adds its ``num_envs`` items in one call;
- ``brax``: ``UniformSamplingQueue``, one queue per task, driven through
  ``insert_internal`` / ``sample_internal`` (its ``insert`` / ``sample`` wrappers keep a
  host-side size counter that cannot run inside ``lax.scan``).

Timing: for each library the same jitted function runs ``--steps`` insert+sample steps in
one ``lax.scan`` (the items to insert and the sample keys precomputed as the scan's input,
the buffer donated and carried from call to call, so no dispatch, item generation or
buffer copy is timed). The libraries run interleaved, ``--repeats`` times, each first in
turn; the table gives the median (and minimum) microseconds per step, and each ratio is
the median over the repeats of the two libraries' back-to-back times. Every sampled leaf
is consumed, and every sample is checked to hold only its own task's items.

    python benchmarks/replay_buffer.py
    python benchmarks/replay_buffer.py --capacity 1000 50000 200000 --num-envs 8
    python benchmarks/replay_buffer.py --libraries ours flashbax
    python benchmarks/replay_buffer.py --smoke

flashbax is a benchmark-only reference (``pip install flashbax``); without it its column is
skipped, as brax's is without brax.
"""

from __future__ import annotations

import argparse
import functools
import importlib.metadata
import statistics
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

try:
    from robust_options.qlearning import replay
except ImportError:
    from robust_options import replay

TASKS = 2
PER_TASK = 32
LIBRARIES = ("ours", "flashbax", "brax")


class Transition(NamedTuple):
    """What the deep agents' buffer stores for one step of one task."""

    state: jax.Array
    action: jax.Array
    reward: jax.Array
    terminated: jax.Array
    next_state: jax.Array


@functools.partial(jax.jit, static_argnums=(1, 2))
def transitions(key: jax.Array, shape: tuple[int, ...], state_dim: int) -> Transition:
    """Random transitions with leading ``shape = (tasks, ...)``; task ``k``'s reward is ``k``.

    The reward marks the task a stored item belongs to, so a sample can be checked to come
    from its own task's buffer.
    """
    k1, k2, k3, k4 = jax.random.split(key, 4)
    task = jnp.arange(shape[0], dtype=jnp.float32).reshape((-1,) + (1,) * (len(shape) - 1))
    return Transition(
        state=jax.random.normal(k1, (*shape, state_dim), jnp.float32),
        action=jax.random.randint(k2, shape, 0, 3, jnp.int32),
        reward=jnp.broadcast_to(task, shape),
        terminated=jax.random.bernoulli(k3, 0.05, shape),
        next_state=jax.random.normal(k4, (*shape, state_dim), jnp.float32),
    )


class Bench(NamedTuple):
    """One library on the pattern: a full buffer state and its jittable insert+sample step."""

    state: Any
    step: Callable[[Any, Transition, jax.Array], tuple[Any, Transition]]


def ours(capacity: int, num_envs: int, state_dim: int) -> Bench:
    example = jax.tree.map(lambda x: x[0, 0], transitions(jax.random.key(0), (1, 1), state_dim))
    buffer = replay.init(example, TASKS, capacity)
    buffer = buffer.replace(
        data=transitions(jax.random.key(1), (TASKS, capacity), state_dim),
        size=jnp.full((TASKS,), capacity, jnp.int32),
    )
    active = jnp.ones((TASKS,), bool)

    def step(buffer, items, key):
        buffer = replay.extend(buffer, items, active)
        return buffer, replay.sample(buffer, key, PER_TASK)

    return Bench(buffer, step)


def flashbax(capacity: int, num_envs: int, state_dim: int) -> Bench:
    import flashbax as fbx

    example = jax.tree.map(lambda x: x[0, 0], transitions(jax.random.key(0), (1, 1), state_dim))
    buffer = fbx.make_item_buffer(
        max_length=capacity, min_length=1, sample_batch_size=PER_TASK, add_batches=True
    )
    state = jax.vmap(lambda _: buffer.init(example))(jnp.arange(TASKS))
    full = transitions(jax.random.key(1), (TASKS, capacity), state_dim)
    state = state.replace(
        experience=jax.tree.map(lambda x: x[:, None], full),  # (tasks, add batch 1, time, ...)
        is_full=jnp.ones((TASKS,), bool),
        current_index=jnp.zeros((TASKS,), state.current_index.dtype),
    )

    def step(state, items, key):
        state = jax.vmap(buffer.add)(state, items)
        batch = jax.vmap(buffer.sample)(state, jax.random.split(key, TASKS))
        return state, batch.experience

    return Bench(state, step)


def brax(capacity: int, num_envs: int, state_dim: int) -> Bench:
    from brax.training.replay_buffers import UniformSamplingQueue

    example = jax.tree.map(lambda x: x[0, 0], transitions(jax.random.key(0), (1, 1), state_dim))
    queue = UniformSamplingQueue(capacity, example, PER_TASK)
    full = transitions(jax.random.key(1), (TASKS, capacity), state_dim)
    states = [
        queue.insert_internal(
            queue.init(jax.random.key(10 + k)), jax.tree.map(lambda x, k=k: x[k], full)
        )
        for k in range(TASKS)
    ]

    def step(states, items, key):
        del key  # each queue carries its own
        new_states, batches = [], []
        for k, state in enumerate(states):
            item = jax.tree.map(lambda x, k=k: x[k], items)
            state, batch = queue.sample_internal(queue.insert_internal(state, item))
            new_states.append(state)
            batches.append(batch)
        return new_states, jax.tree.map(lambda *xs: jnp.stack(xs), *batches)

    return Bench(states, step)


BUILDERS = {"ours": ours, "flashbax": flashbax, "brax": brax}


def timer(bench: Bench, steps: int, num_envs: int, state_dim: int) -> Callable[[], float]:
    """Compiles ``steps`` scanned steps and returns a function timing one call (s per step).

    Every leaf of every sampled batch is consumed (summed), as the loop's update reads them
    all, and every sample is checked to be ``(tasks, 32)`` items from its own task's buffer.
    """
    items = transitions(jax.random.key(5), (TASKS, steps, num_envs), state_dim)
    xs = (
        jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), items),
        jax.random.split(jax.random.key(6), steps),
    )
    task = jnp.arange(TASKS, dtype=jnp.float32)[:, None]

    def run(state, xs):
        def body(carry, x):
            state, total, own = carry
            state, batch = bench.step(state, *x)
            assert batch.state.shape == (TASKS, PER_TASK, state_dim), batch.state.shape
            assert batch.reward.shape == batch.action.shape == (TASKS, PER_TASK)
            total += sum(leaf.astype(jnp.float32).sum() for leaf in jax.tree.leaves(batch))
            return (state, total, own & jnp.all(batch.reward == task)), None

        return jax.lax.scan(body, (state, jnp.float32(0), jnp.bool_(True)), xs)[0]

    run = jax.jit(run, donate_argnums=0)
    carry = {"state": bench.state}

    def once() -> float:
        start = time.perf_counter()
        state, total, own = run(carry["state"], xs)
        jax.block_until_ready((state, total, own))
        elapsed = time.perf_counter() - start
        assert bool(own), "a sample mixed the tasks' buffers"
        carry["state"] = state
        return elapsed / steps

    once()  # compiles
    return once


def available(names: list[str]) -> list[str]:
    """The requested libraries that import, with a line for each one skipped."""
    found = []
    for name in names:
        module = {"flashbax": "flashbax", "brax": "brax.training.replay_buffers"}.get(name)
        if module is not None:
            try:
                __import__(module)
            except ImportError:
                print(f"{name} is not installed: its column is skipped")
                continue
        found.append(name)
    return found


def versions(names: list[str]) -> str:
    out = [f"jax {jax.__version__}"]
    for name in names:
        if name != "ours":
            out.append(f"{name} {importlib.metadata.version(name)}")
    return ", ".join(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--capacity",
        type=int,
        nargs="+",
        default=[10_000, 50_000],
        help="transitions per task's buffer (default: 10000 50000)",
    )
    parser.add_argument(
        "--steps",
        type=int,
        default=2_000,
        help="insert+sample steps in one timed scan (default: 2000)",
    )
    parser.add_argument(
        "--repeats", type=int, default=7, help="timed scans per library, interleaved (default: 7)"
    )
    parser.add_argument(
        "--num-envs",
        type=int,
        default=1,
        help="transitions inserted per task per step (default: 1)",
    )
    parser.add_argument(
        "--state-dim",
        type=int,
        default=4,
        help="physical state size (4 for CartPole and for Acrobot; default: 4)",
    )
    parser.add_argument(
        "--libraries",
        nargs="+",
        choices=LIBRARIES,
        default=list(LIBRARIES),
        help="which buffers to time (default: all; ratios need ours)",
    )
    parser.add_argument(
        "--smoke",
        action="store_true",
        help="tiny sizes (capacity 256, 50 steps, 3 repeats): checks that the script runs",
    )
    args = parser.parse_args()
    if args.smoke:
        args.capacity, args.steps, args.repeats = [256], 50, 3
    names = available(args.libraries)
    print(
        f"{versions(names)} on {jax.devices()[0].platform}; {TASKS} tasks x {args.num_envs} "
        f"inserts + {PER_TASK} samples per step, state float32[{args.state_dim}]; "
        f"{args.steps} steps per scan, {args.repeats} repeats; us per step, median (min)"
    )
    others = [n for n in names if n != "ours"] if "ours" in names else []
    header = ["capacity"] + names + [f"{n}/ours" for n in others]
    print("| " + " | ".join(header) + " |")
    print("|" + "---:|" * len(header))
    for capacity in args.capacity:
        runs = {}
        for name in names:
            bench = BUILDERS[name](capacity, args.num_envs, args.state_dim)
            runs[name] = timer(bench, args.steps, args.num_envs, args.state_dim)
        times: dict[str, list[float]] = {name: [] for name in runs}
        for r in range(args.repeats):  # interleaved, each library first in turn
            for name in names[r % len(names) :] + names[: r % len(names)]:
                times[name].append(runs[name]())
        cells = [f"{capacity:,}"]
        cells += [
            f"{statistics.median(times[n]) * 1e6:.1f} ({min(times[n]) * 1e6:.1f})" for n in names
        ]
        cells += [
            f"{statistics.median(a / b for a, b in zip(times[n], times['ours'], strict=True)):.2f}x"
            for n in others
        ]
        print("| " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
