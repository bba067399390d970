"""The search space: traced fields of a family's config and the values each may take.

A *space* maps traced fields (those declared ``traced=True`` in the searched config
class, :func:`~robust_options.config.traced_fields`) to values: an explicit
list, or a log / linear range, continuous or with a point count. The candidates (a grid,
or random draws, plus the base config) differ only in traced fields, so they share one
compiled function.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import typing
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import tomllib

from robust_options.config import traced_fields


@dataclasses.dataclass(frozen=True)
class Dimension:
    """One searched field.

    Attributes:
      name: a traced field of the searched config class.
      kind: ``"values"`` (an explicit list), ``"log"`` or ``"linear"`` (a range).
      values: the list (``"values"``).
      low, high: the range's bounds (``low < high``; both > 0 for ``"log"``).
      num: points of a range on a grid (``None``: continuous; random search only).
    """

    name: str
    kind: str
    values: tuple[float, ...] = ()
    low: float = math.nan
    high: float = math.nan
    num: int | None = None

    def points(self) -> tuple[float, ...] | None:
        """The finite set of values, or ``None`` for a continuous range."""
        if self.kind == "values":
            return self.values
        if self.num is None:
            return None
        if self.kind == "log":
            return tuple(np.geomspace(self.low, self.high, self.num).tolist())
        return tuple(np.linspace(self.low, self.high, self.num).tolist())

    def draw(self, rng: np.random.Generator) -> float:
        """One value at random: uniform over the points, or (log-)uniform over the range."""
        points = self.points()
        if points is not None:
            return points[rng.integers(len(points))]
        if self.kind == "log":
            return float(np.exp(rng.uniform(np.log(self.low), np.log(self.high))))
        return float(rng.uniform(self.low, self.high))

    def spec(self) -> str:
        """The dimension as ``parse_dimension`` reads it."""
        if self.kind == "values":
            return ",".join(repr(v) for v in self.values)
        tail = "" if self.num is None else f":{self.num}"
        return f"{self.kind}:{self.low!r}:{self.high!r}{tail}"


def _bad(name: str, text: Any, requirement: str) -> ValueError:
    return ValueError(f"search space {name}={text}: {requirement}")


def _number(name: str, text: str, spec: Any) -> float:
    try:
        value = float(text)
    except ValueError:
        raise _bad(name, spec, f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise _bad(name, spec, f"{text!r} is not finite")
    return value


def check_field(name: str, config_cls: type) -> None:
    """``name`` is a field of ``config_cls`` that can be traced, or a ValueError says why."""
    fields = {f.name for f in dataclasses.fields(config_cls)}
    traced = ", ".join(traced_fields(config_cls))
    if name not in fields:
        raise ValueError(
            f"search space: unknown field {name!r} of {config_cls.__name__}; searchable "
            f"fields: {traced}"
        )
    if name not in traced_fields(config_cls):
        raise ValueError(
            f"search space: {name!r} is static (it sets an array shape, a loop length or a "
            f"code path, so it cannot vary inside one compiled call); searchable fields: "
            f"{traced}"
        )


def parse_dimension(name: str, spec: str | Sequence[float], config_cls: type) -> Dimension:
    """``v1,v2,...`` | ``log:lo:hi[:n]`` | ``linear:lo:hi[:n]`` (or a list) -> a Dimension
    of a traced field of ``config_cls``."""
    check_field(name, config_cls)
    if not isinstance(spec, str):
        items = list(spec)
        if not items:
            raise _bad(name, items, "an empty list of values")
        return Dimension(name, "values", tuple(_number(name, str(v), items) for v in items))
    head, _, rest = spec.partition(":")
    if head not in ("log", "linear"):
        texts = [t.strip() for t in spec.split(",")]
        if not spec.strip() or any(not t for t in texts):
            raise _bad(name, repr(spec), "an empty value; give v1,v2,... or log:lo:hi[:n]")
        return Dimension(name, "values", tuple(_number(name, t, spec) for t in texts))
    parts = rest.split(":")
    if len(parts) not in (2, 3):
        raise _bad(name, spec, f"a range must look like {head}:low:high or {head}:low:high:n")
    low, high = (_number(name, t, spec) for t in parts[:2])
    if not low < high:
        raise _bad(name, spec, f"an empty range: low ({low!r}) must be < high ({high!r})")
    if head == "log" and low <= 0:
        raise _bad(name, spec, f"a log range needs bounds > 0, got low {low!r}")
    num = None
    if len(parts) == 3:
        if not parts[2].isdigit() or int(parts[2]) < 1:
            raise _bad(name, spec, f"the point count {parts[2]!r} must be an integer >= 1")
        num = int(parts[2])
    return Dimension(name, head, low=low, high=high, num=num)


def parse_space(items: Sequence[str], config_cls: type) -> dict[str, Dimension]:
    """``["learning_rate=log:1e-4:1e-3", "exploration_steps=5000,10000"]`` -> the space
    (of ``config_cls``'s traced fields)."""
    space: dict[str, Dimension] = {}
    for item in items:
        name, eq, spec = item.partition("=")
        if not eq or not name:
            raise ValueError(f"search space item {item!r} must look like field=spec")
        name = name.strip().replace("-", "_")
        if name in space:
            raise ValueError(f"search space: field {name!r} is given twice")
        space[name] = parse_dimension(name, spec, config_cls)
    return space


def load_space(path: str | os.PathLike, config_cls: type) -> dict[str, Dimension]:
    """A space file: a JSON or TOML table of ``field = "spec"`` or ``field = [values]``."""
    with open(path, "rb") as f:
        table = tomllib.load(f) if os.fspath(path).endswith(".toml") else json.load(f)
    if not isinstance(table, dict) or not table:
        raise ValueError(f"search space file {path} must hold a non-empty table of fields")
    return {name: parse_dimension(name, spec, config_cls) for name, spec in table.items()}


def _as_field(name: str, value: float, config_cls: type) -> Any:
    """``value`` in the type of ``config_cls.<name>`` (ranges of int fields are rounded)."""
    kind = typing.get_type_hints(config_cls)[name]
    return round(value) if kind is int else float(value)


def candidates(
    space: Mapping[str, Dimension],
    method: str,
    num_configs: int,
    seed: int,
    base: Any,
) -> list[dict[str, Any]]:
    """The searched values of every candidate, the base config's first, without repeats.

    ``grid``: the product of every dimension's points (ranges need a point count).
    ``random``: ``num_configs`` draws (a seeded numpy generator, so a resumed search
    draws the same candidates).
    """
    for name in space:
        check_field(name, type(base))
    if method == "grid":
        axes = []
        for dim in space.values():
            points = dim.points()
            if points is None:
                raise _bad(dim.name, dim.spec(), "grid search needs a point count (…:low:high:n)")
            axes.append(points)
        draws = [dict(zip(space, p, strict=True)) for p in itertools.product(*axes)]
    elif method == "random":
        rng = np.random.default_rng(seed)
        draws = [{n: d.draw(rng) for n, d in space.items()} for _ in range(num_configs)]
    else:
        raise ValueError(f"method must be 'grid' or 'random', got {method!r}")
    out = [{n: getattr(base, n) for n in space}]
    for draw in draws:
        values = {n: _as_field(n, v, type(base)) for n, v in draw.items()}
        if values not in out:
            out.append(values)
    return out


def configs_of(base: Any, values: Sequence[Mapping[str, Any]]) -> list[Any]:
    """Each candidate as a validated config (a bad value fails here, naming the field)."""
    out = []
    for v in values:
        try:
            out.append(dataclasses.replace(base, **v))
        except ValueError as err:
            raise ValueError(f"search space gives a bad config {dict(v)}: {err}") from None
    return out
