"""Per-task facts of the paper's experiments, in one place: :class:`TaskSpec`.

Each environment module defines its ``TASK`` (``cartpole.TASK``, ``acrobot.TASK``) next to
its params; ``robust_options.envs.TASKS`` maps names to them. The uncertainty sets, the
sweeps, the search's objective, the experiments and the benchmarks read the uncertain
field, its range, the sampling distribution, the evaluation grid and the solved threshold
from there. The distributions the sets are sampled from live here too, so that a spec can
name one without importing :mod:`robust_options.envs.sets`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

# Evenly spaced grid values (``lo:hi:n``, the paper's grids, the even sets) are rounded to
# this many decimals, so that a grid point reads, saves and keys a table as it is written
# (0.5, not 0.49999999999999994) and equal points compare equal wherever they were made.
GRID_DECIMALS = 6


@dataclasses.dataclass(frozen=True)
class TruncatedNormal:
    """A normal distribution truncated to ``[low, high]``."""

    mean: float
    std: float
    low: float
    high: float

    def __post_init__(self) -> None:
        if not (np.isfinite([self.mean, self.std, self.low, self.high]).all() and self.std > 0):
            raise ValueError(f"TruncatedNormal needs finite values and std > 0, got {self}")
        if not self.low < self.high:
            raise ValueError(
                f"TruncatedNormal needs low < high, got low={self.low}, high={self.high}"
            )

    def sample(self, key: jax.Array, n: int) -> np.ndarray:
        lower, upper = (self.low - self.mean) / self.std, (self.high - self.mean) / self.std
        z = jax.random.truncated_normal(key, lower, upper, (n,), jnp.float32)
        return np.clip(self.mean + self.std * np.asarray(z, np.float64), self.low, self.high)


@dataclasses.dataclass(frozen=True)
class Uniform:
    """A uniform distribution on ``[low, high]``."""

    low: float
    high: float

    def __post_init__(self) -> None:
        if not (np.isfinite([self.low, self.high]).all() and self.low < self.high):
            raise ValueError(
                f"Uniform needs finite low < high, got low={self.low}, high={self.high}"
            )

    def sample(self, key: jax.Array, n: int) -> np.ndarray:
        u = jax.random.uniform(key, (n,), jnp.float32, self.low, self.high)
        return np.asarray(u, np.float64)


def linspace(low: float, high: float, num: int) -> tuple[float, ...]:
    """``num`` evenly spaced values, rounded to :data:`GRID_DECIMALS` decimals (as the
    spec grammar's ``lo:hi:n``)."""
    return tuple(np.round(np.linspace(low, high, num), GRID_DECIMALS).tolist())


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """One task of the paper: which field is uncertain, and how it is sampled and evaluated.

    Attributes:
      name: the environment's registry name (``envs.make(name)``).
      params_type: its params dataclass.
      field: the uncertain field of ``params_type``.
      unit: the field's unit, for figure axes.
      range: the paper's range of the field, ``(low, high)``.
      distribution: the paper's distribution of the field's sampled models.
      grid: the paper's evaluation grid of the field.
      solved: the return at or above which an episode counts as solved.
      reward_per_step: the extreme reward of one step, its sign that of every reward: +1
        (returns span ``[0, T]``), -1 (``[-T, 0]``) or, for a cost task, the largest cost
        of a step at the nominal model, negated (Pendulum's ``-(pi^2 + 0.1 * 8^2 + 0.001
        * 2^2)``).
      box: the task's default box (:func:`robust_options.envs.boxes.paper_box`), one
        ``(field, low, high)`` per varied field; empty (the default) means the 1-D box of
        ``range`` over ``field``.
    """

    name: str
    params_type: type
    field: str
    unit: str
    range: tuple[float, float]
    distribution: Any
    grid: tuple[float, ...]
    solved: float
    reward_per_step: float
    box: tuple[tuple[str, float, float], ...] = ()

    def __post_init__(self) -> None:
        names = {f.name for f in dataclasses.fields(self.params_type)}
        if self.field not in names:
            raise ValueError(f"{self.params_type.__name__} has no field {self.field!r}")
        box = []
        for entry in self.box:
            if len(entry) != 3:
                raise ValueError(
                    f"{self.name}'s box: an entry is (field, low, high), got {entry!r}"
                )
            name, low, high = entry[0], float(entry[1]), float(entry[2])
            if name not in names:
                raise ValueError(
                    f"{self.name}'s box: {self.params_type.__name__} has no field {name!r}"
                )
            if not (np.isfinite([low, high]).all() and low < high):
                raise ValueError(
                    f"{self.name}'s box: {name!r} needs finite low < high, got {entry!r}"
                )
            box.append((name, low, high))
        if len({name for name, _, _ in box}) != len(box):
            raise ValueError(f"{self.name}'s box names a field twice: {self.box!r}")
        object.__setattr__(self, "box", tuple(box))  # frozen: normalised once, here
        low, high = self.range
        d = self.distribution
        if (d.low, d.high) != (low, high):
            raise ValueError(f"{self.name}: distribution {d} does not span range {self.range}")

    @property
    def nominal(self) -> float:
        """The field's value in the nominal model (the params' default)."""
        (f,) = (f for f in dataclasses.fields(self.params_type) if f.name == self.field)
        return float(f.default)

    @property
    def axis_label(self) -> str:
        """``field [unit]``, for figure axes."""
        return f"{self.field} [{self.unit}]"

    def return_range(self, max_steps: int) -> tuple[float, float]:
        """The span of an episode's return over ``max_steps`` steps."""
        low, high = sorted((0.0, self.reward_per_step * max_steps))
        return low, high
