"""A uniform replay buffer per task: a pytree ring buffer with a leading task axis.

Every leaf of :attr:`ReplayBuffer.data` has shape ``(num_tasks, capacity, ...)``; each
task has its own write position and fill level, so a task that has spent its episode
budget stops writing while the others go on. Extending writes one row per parallel
environment of each task in place (``.at[].set``: O(1)); sampling draws ``batch``
indices per task uniformly from the filled rows with an explicit key.

Why not brax's ``UniformSamplingQueue``: it flattens a transition into one float row
(the action and the termination flag become floats), and once full it ``jnp.roll``\\ s the
whole buffer on every insert, an O(capacity) copy per step. ``benchmarks/replay_buffer.py``
measures both on the training loop's pattern (insert one transition per task, sample a
batch): this buffer is the faster, and the gap grows with the capacity.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Transition:
    """One step of one task as the replay buffer stores it.

    ``state`` is the *physical* state (``EnvState.physics``) so that a robust target can
    step it through every model; ``next_state`` is the observed outcome before any
    auto-reset; ``terminated`` excludes truncation (time limits bootstrap).
    """

    state: jax.Array
    action: jax.Array
    reward: jax.Array
    terminated: jax.Array
    next_state: jax.Array


@struct.dataclass
class ToldTransition(Transition):
    """A :class:`Transition` of a privileged agent, with the ``omega`` of the model it was
    acted in (the agent is told it; its target bootstraps at that ``omega``)."""

    omega: jax.Array


@struct.dataclass
class ReplayBuffer:
    """Ring buffers for ``num_tasks`` tasks.

    Attributes:
      data: a pytree whose leaves have shape ``(num_tasks, capacity, ...)``.
      position: ``(num_tasks,)`` int32, the row each task writes next.
      size: ``(num_tasks,)`` int32, the number of filled rows of each task.
    """

    data: Any
    position: jax.Array
    size: jax.Array

    @property
    def capacity(self) -> int:
        """Transitions each task's ring holds."""
        return jax.tree.leaves(self.data)[0].shape[1]


def init(example: Any, num_tasks: int, capacity: int) -> ReplayBuffer:
    """An empty buffer holding ``capacity`` items like ``example`` for each task."""
    data = jax.tree.map(
        lambda x: jnp.zeros((num_tasks, capacity, *jnp.shape(x)), jnp.result_type(x)), example
    )
    zeros = jnp.zeros((num_tasks,), jnp.int32)
    return ReplayBuffer(data=data, position=zeros, size=zeros)


def extend(buffer: ReplayBuffer, items: Any, mask: jax.Array) -> ReplayBuffer:
    """Writes ``n`` items per task (leaves ``(num_tasks, n, ...)``) where ``mask`` holds.

    The ``n`` items (one per parallel environment) go to consecutive rows from the task's
    write position, wrapping around; ``n`` must be at most the capacity, so that they land
    in distinct rows. A masked-out task's rows are rewritten with their old content and
    its position and size do not move: a task that stopped acting keeps its buffer.
    """
    n = jax.tree.leaves(items)[0].shape[1]
    tasks = jnp.arange(buffer.position.shape[0])[:, None]
    rows = (buffer.position[:, None] + jnp.arange(n)) % buffer.capacity

    def write(stored: jax.Array, item: jax.Array) -> jax.Array:
        old = stored[tasks, rows]
        keep = mask.reshape(mask.shape + (1,) * (item.ndim - 1))
        return stored.at[tasks, rows].set(jnp.where(keep, item, old))

    step = mask.astype(jnp.int32) * n
    return ReplayBuffer(
        data=jax.tree.map(write, buffer.data, items),
        position=(buffer.position + step) % buffer.capacity,
        size=jnp.minimum(buffer.size + step, buffer.capacity),
    )


def sample(buffer: ReplayBuffer, key: jax.Array, batch: int) -> Any:
    """``batch`` items per task, uniformly with replacement (leaves ``(num_tasks, batch, ...)``).

    The buffer must hold at least one item per task (training samples only after
    ``learning_starts`` steps).
    """
    num_tasks = buffer.position.shape[0]
    rows = jax.random.randint(key, (num_tasks, batch), 0, jnp.maximum(buffer.size, 1)[:, None])
    tasks = jnp.arange(num_tasks)[:, None]
    return jax.tree.map(lambda stored: stored[tasks, rows], buffer.data)
