"""Devices: one CPU device per core, and a run's seeds split over the devices.

A run's seeds are independent, so :func:`robust_options.runner.run` gives each device a
group of them (``vmap`` within the group) and dispatches every group's chunk before waiting
for any: on CPU, with one XLA device per core (``train.py`` asks for them), the cores train
side by side instead of one core running every seed's small matrix products in turn
(BENCHMARKS.md measures it). Seed ``i`` computes what it would in one batch of all the
seeds, in groups of two or more, bit for bit for the agents measured (tested on two CPU
devices), except those with the per-model target (``static-robust*``), whose sums round
otherwise from their first few thousand updates on: a run is reproducible on machines with
as many devices, and is resumed exactly on such a machine.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np


def request_cpu_devices(count: int | None = None) -> None:
    """Asks jax for ``count`` CPU devices (default: one per core this process may run on),
    so that a run's seeds (:class:`SeedSplit`) and ``evaluate_grid(..., devices=)``'s queue
    can use every core.

    Only jax's start reads it: call it before jax's first computation (importing
    ``robust_options.envs`` is one); afterwards jax's devices stay as they are.
    """
    if count is None:
        count = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    with contextlib.suppress(RuntimeError):  # raised once jax has started
        jax.config.update("jax_num_cpu_devices", count or 1)


# The fewest seeds a group holds (where the run has that many): XLA compiles a batch of one
# seed without its batch axis, whose sums may round otherwise than the same seed's in a
# batch; batches of two or more agree seed for seed (tests/test_runner.py).
SMALLEST_GROUP = 2


def seed_groups(num_seeds: int, num_devices: int) -> tuple[slice, ...]:
    """Contiguous groups of ``range(num_seeds)``, one per device but none of fewer than
    :data:`SMALLEST_GROUP` seeds (unless the run has fewer), the larger first and none two
    seeds larger than another: 5 seeds on 2 devices are ``0:3`` and ``3:5``, 3 seeds one
    group."""
    if num_seeds < 1 or num_devices < 1:
        raise ValueError(f"need >= 1 seed and device, got {num_seeds} and {num_devices}")
    count = max(1, min(num_devices, num_seeds // SMALLEST_GROUP))
    sizes = [num_seeds // count + (i < num_seeds % count) for i in range(count)]
    ends = np.cumsum(sizes)
    return tuple(slice(int(end - size), int(end)) for size, end in zip(sizes, ends, strict=True))


@dataclasses.dataclass(frozen=True)
class SeedSplit:
    """Where each group of seeds lives (:func:`seed_groups` over ``devices``)."""

    groups: tuple[slice, ...]
    devices: tuple[jax.Device, ...]

    @classmethod
    def over(cls, num_seeds: int, devices: Sequence[jax.Device]) -> SeedSplit:
        """``num_seeds`` seeds over ``devices`` (the first ``num_seeds`` of them)."""
        groups = seed_groups(num_seeds, len(devices))
        return cls(groups, tuple(devices[: len(groups)]))

    def split(self, batched: Any) -> list[Any]:
        """A pytree with a leading seed axis, as one pytree per group on its device."""
        return [
            jax.device_put(jax.tree.map(lambda x, g=group: x[g], batched), device)
            for group, device in zip(self.groups, self.devices, strict=True)
        ]

    def gather(self, parts: Sequence[Any]) -> Any:
        """The groups' pytrees as one, the seeds in order, on the first device."""
        if len(parts) == 1:
            return parts[0]
        moved = jax.device_put(list(parts), self.devices[0])
        return jax.tree.map(lambda *xs: jnp.concatenate(xs), *moved)
