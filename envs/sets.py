"""Finite uncertainty sets: a set of transition models as one batched params pytree.

A robust backup takes the worst case over an uncertainty set ``P`` (the paper, section
"Uncertainty Sets"). Here a set is a nominal model plus the values that some fields take
in each of its ``num_models`` models; :attr:`UncertaintySet.params` is the batched params
pytree (leading axis = models) that ``jax.vmap`` maps a backup over.

Three ways to build one:

* :func:`sample` from a distribution over one or more fields, seeded and reproducible
  on any machine (JAX's threefry); :func:`paper_set` samples a task's uncertain field
  from its :class:`~robust_options.envs.tasks.TaskSpec`'s distribution, :func:`even_set`
  spaces it evenly over the task's range;
* :func:`from_values`, an explicit list of models;
* :func:`grid`, a 1-D grid or the product of grids over several fields.

Every set serialises to JSON (:meth:`UncertaintySet.save`) with its exact values, so a
run records the models it was trained against, and :func:`load` restores it exactly.
:func:`load` also reads the continuous sets of :mod:`robust_options.envs.boxes`, by the
JSON's ``"kind"`` (:data:`READERS`); the spec grammar is :mod:`robust_options.envs.specs`.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import numpy as np

from robust_options.envs import _params
from robust_options.envs.registry import REGISTRY, task_spec
from robust_options.envs.tasks import GRID_DECIMALS


@dataclasses.dataclass(frozen=True)
class UncertaintySet:
    """A finite set of models: ``nominal`` with ``values[field][i]`` in model ``i``.

    Attributes:
      nominal: the (unbatched) model the varied fields are substituted into.
      values: field name -> array with one entry per model (leading axis).
      provenance: how the set was made (a distribution and seed, a list or a grid).
    """

    nominal: Any
    values: Mapping[str, np.ndarray]
    provenance: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.values:
            raise ValueError("an uncertainty set needs at least one varied field")
        traced = _params.traced_fields(self.nominal)
        for name in self.values:
            if name not in traced:
                raise ValueError(
                    f"{type(self.nominal).__name__} has no traced field {name!r}; "
                    f"fields that can vary are {list(traced)}"
                )
        arrays = {k: np.asarray(v, np.float64) for k, v in self.values.items()}
        sizes = {k: (v.shape[0] if v.ndim else None) for k, v in arrays.items()}
        if len(set(sizes.values())) != 1 or None in sizes.values():
            raise ValueError(f"each field needs one value per model; got sizes {sizes}")
        if next(iter(sizes.values())) == 0:
            raise ValueError(f"an uncertainty set needs at least one model; got {sizes}")
        object.__setattr__(self, "values", arrays)
        self.params  # noqa: B018 -- builds the batch once so bad values raise here

    @property
    def num_models(self) -> int:
        return next(iter(self.values.values())).shape[0]

    def __len__(self) -> int:
        return self.num_models

    @property
    def params(self) -> Any:
        """Batched params pytree with a leading model axis of size :attr:`num_models`."""
        return _params.batched(self.nominal, self.num_models, **self.values)

    def model(self, i: int) -> Any:
        """Model ``i`` as unbatched params."""
        return self.nominal.replace(**{k: v[i] for k, v in self.values.items()})

    def to_dict(self) -> dict[str, Any]:
        return {
            "params_type": type(self.nominal).__name__,
            "nominal": _params.to_dict(self.nominal),
            "values": {k: v.tolist() for k, v in self.values.items()},
            "provenance": dict(self.provenance),
        }

    def save(self, path: str | os.PathLike) -> None:
        """Writes the set as JSON; refuses to overwrite an existing file."""
        save_json(self.to_dict(), path)

    def __repr__(self) -> str:
        shown = {k: np.round(v, 4).tolist() for k, v in self.values.items()}
        return f"UncertaintySet({type(self.nominal).__name__}, {self.num_models} models, {shown})"


def save_json(data: Mapping[str, Any], path: str | os.PathLike) -> None:
    """Writes a set's :meth:`~UncertaintySet.to_dict` as JSON; refuses to overwrite a file
    (a run's saved sets are its record of what it trained against)."""
    with open(path, "x") as f:
        json.dump(data, f, indent=2)


def saved_params_type(data: Mapping[str, Any]) -> type:
    """The params type named by a saved set, among the registered environments'
    (:data:`~robust_options.envs.registry.REGISTRY`), so register a custom task first."""
    known = {env.params_type.__name__: env.params_type for env in REGISTRY.values()}
    try:
        return known[data["params_type"]]
    except KeyError:
        raise ValueError(
            f"unknown params_type {data.get('params_type')!r}; expected one of {sorted(known)} "
            "(a custom task's params are known once envs.register has run)"
        ) from None


# Readers of the saved sets that are not finite, by their JSON's "kind": the box module adds
# "box" when imported (it builds on this one, so this one cannot import it; the package
# robust_options.envs imports both).
READERS: dict[str, Callable[[Mapping[str, Any]], Any]] = {}


def from_dict(data: Mapping[str, Any]) -> Any:
    """Inverse of :meth:`UncertaintySet.to_dict`, and of the ``to_dict`` of every kind in
    :data:`READERS` (a :class:`~robust_options.envs.boxes.Box` when ``data["kind"]`` is
    ``"box"``): an :class:`UncertaintySet` or a box."""
    reader = READERS.get(data.get("kind", ""))
    if reader is not None:
        return reader(data)
    nominal = _params.from_dict(saved_params_type(data), data["nominal"])
    return UncertaintySet(nominal, data["values"], data.get("provenance", {}))


def load(path: str | os.PathLike) -> Any:
    """Reads a set written by :meth:`UncertaintySet.save` or a box's ``save``."""
    with open(path) as f:
        return from_dict(json.load(f))


def sample(
    nominal: Any, distributions: Mapping[str, Any], num_models: int, seed: int
) -> UncertaintySet:
    """``num_models`` models with each field drawn independently from its distribution."""
    if num_models < 1:
        raise ValueError(f"num_models must be >= 1, got {num_models}")
    if not distributions:
        raise ValueError("sample needs a distribution for at least one field")
    key = jax.random.key(seed)
    values = {
        name: dist.sample(jax.random.fold_in(key, i), num_models)
        for i, (name, dist) in enumerate(sorted(distributions.items()))
    }
    provenance = {
        "kind": "sample",
        "seed": seed,
        "distributions": {
            name: {"type": type(d).__name__, **dataclasses.asdict(d)}
            for name, d in distributions.items()
        },
    }
    return UncertaintySet(nominal, values, provenance)


def from_values(nominal: Any, **fields: Sequence[float]) -> UncertaintySet:
    """An explicit list of models: the i-th model takes the i-th value of every field."""
    return UncertaintySet(nominal, fields, {"kind": "list"})


def grid(nominal: Any, **fields: Sequence[float]) -> UncertaintySet:
    """Every combination of the given values (a 1-D grid for one field)."""
    empty = [name for name, vals in fields.items() if len(vals) == 0]
    if empty:
        raise ValueError(f"grid values for {empty} are empty")
    names = list(fields)
    combos = list(itertools.product(*(fields[n] for n in names)))
    values = {n: [c[i] for c in combos] for i, n in enumerate(names)}
    provenance = {"kind": "grid", "axes": {n: list(map(float, fields[n])) for n in names}}
    return UncertaintySet(nominal, values, provenance)


def paper_set(
    env_name: str,
    seed: int = 0,
    num_models: int = 5,
    nominal: Any = None,
    include_nominal: bool = True,
) -> UncertaintySet:
    """The paper's uncertainty set for ``env_name``: ``num_models`` samples of its task's
    uncertain field from the task's distribution (``envs.TASKS[env_name]``).

    With ``include_nominal`` (the default) the nominal model is model 0, before the
    samples. The paper's sets need not contain the nominal model, and sampled ones rarely
    do, but the agent acts in it: without it the robust target's worst case is taken over
    models other than the one trained in.
    """
    task = task_spec(env_name, "paper uncertainty set")
    nominal = task.params_type() if nominal is None else nominal
    sampled = sample(nominal, {task.field: task.distribution}, num_models, seed)
    if not include_nominal:
        return sampled
    values = np.concatenate([[float(getattr(nominal, task.field))], sampled.values[task.field]])
    provenance = {**sampled.provenance, "nominal_included": True}
    return UncertaintySet(nominal, {task.field: values}, provenance)


def even_set(env_name: str, num_models: int = 5, nominal: Any = None) -> UncertaintySet:
    """``num_models`` evenly spaced values of the task's uncertain field over the paper's
    range (``envs.TASKS[env_name].range``, ends included), with the nominal model first.

    The paper samples its sets from a distribution over the range; a small sample rarely
    reaches the ends, so this set is the one that covers the range a robustness claim is
    about. The nominal value is not repeated when it lies on the grid.
    """
    task = task_spec(env_name, "paper range")
    if num_models < 1:
        raise ValueError(f"num_models must be an integer >= 1, got {num_models!r}")
    nominal = task.params_type() if nominal is None else nominal
    centre = float(getattr(nominal, task.field))
    spaced = np.round(np.linspace(*task.range, num_models), GRID_DECIMALS)
    values = [centre, *(v for v in spaced.tolist() if not np.isclose(v, centre))]
    provenance = {"kind": "even", "range": list(task.range), "nominal_included": True}
    return UncertaintySet(nominal, {task.field: values}, provenance)
