"""Uncertainty sets: finite sets of transition models as one batched params pytree.

A robust backup takes the worst case over an uncertainty set ``P`` (the paper, section
"Uncertainty Sets"). Here a set is a nominal model plus the values that some fields take
in each of its ``num_models`` models; :attr:`UncertaintySet.params` is the batched params
pytree (leading axis = models) that ``jax.vmap`` maps a backup over.

Three ways to build one:

* :func:`sample` from a distribution over one or more fields, seeded and reproducible
  on any machine (JAX's threefry); :func:`paper_set` samples a task's uncertain field
  from its :class:`~robust_options.envs.tasks.TaskSpec`'s distribution;
* :func:`from_values`, an explicit list of models;
* :func:`grid`, a 1-D grid or the product of grids over several fields.

Every set serialises to JSON (:meth:`UncertaintySet.save`) with its exact values, so a
run records the models it was trained against, and :func:`load` restores it exactly.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from robust_options.envs import _params
from robust_options.envs.tasks import TruncatedNormal, Uniform

DISTRIBUTIONS: dict[str, type] = {"TruncatedNormal": TruncatedNormal, "Uniform": Uniform}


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
        n = self.num_models
        batched = jax.tree.map(lambda x: jnp.broadcast_to(x, (n, *jnp.shape(x))), self.nominal)
        return batched.replace(**self.values)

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
        with open(path, "x") as f:
            json.dump(self.to_dict(), f, indent=2)

    def __repr__(self) -> str:
        shown = {k: np.round(v, 4).tolist() for k, v in self.values.items()}
        return f"UncertaintySet({type(self.nominal).__name__}, {self.num_models} models, {shown})"


def from_dict(data: Mapping[str, Any]) -> UncertaintySet:
    """Inverse of :meth:`UncertaintySet.to_dict`; the params type is looked up among the
    registered environments' (``envs.REGISTRY``), so register a custom task first."""
    from robust_options.envs import REGISTRY

    known = {env.params_type.__name__: env.params_type for env in REGISTRY.values()}
    try:
        params_type = known[data["params_type"]]
    except KeyError:
        raise ValueError(
            f"unknown params_type {data.get('params_type')!r}; expected one of {sorted(known)} "
            "(a custom task's params are known once envs.register has run)"
        ) from None
    nominal = _params.from_dict(params_type, data["nominal"])
    return UncertaintySet(nominal, data["values"], data.get("provenance", {}))


def load(path: str | os.PathLike) -> UncertaintySet:
    """Reads a set written by :meth:`UncertaintySet.save`."""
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


def parse_spec(spec: str) -> tuple[str, dict[str, np.ndarray]]:
    """``"TASK:field=lo:hi:n[,field=v1/v2/...]"`` -> ``(task, {field: values})``.

    ``lo:hi:n`` is ``n`` evenly spaced values (rounded to 6 decimals); ``v1/v2/...`` an
    explicit list. The syntax of sweep grids and of ``--uncertainty``.
    """
    from robust_options.envs import REGISTRY

    task, sep, axes_text = spec.partition(":")
    if not sep or task not in REGISTRY:
        raise ValueError(
            f"{spec!r} must look like 'TASK:field=lo:hi:n' with TASK one of {sorted(REGISTRY)}"
        )
    axes: dict[str, np.ndarray] = {}
    for axis in axes_text.split(","):
        name, eq, values = axis.partition("=")
        if not eq or not name:
            raise ValueError(f"axis {axis!r} of {spec!r} must look like 'field=lo:hi:n'")
        try:
            if "/" in values or ":" not in values:
                axes[name] = np.array([float(v) for v in values.split("/")])
            else:
                lo, hi, n = values.split(":")
                axes[name] = np.round(np.linspace(float(lo), float(hi), int(n)), 6)
        except ValueError as err:
            raise ValueError(f"cannot read the values {values!r} of axis {name!r}") from err
        if axes[name].size == 0:
            raise ValueError(f"axis {name!r} of {spec!r} is empty")
    return task, axes


def from_spec(spec: str, nominal: Any = None) -> tuple[str, UncertaintySet]:
    """A task's set from ``"TASK:field=v1/v2/..."`` (or ``lo:hi:n``; several fields: their
    product), with the nominal model first when the grid does not hold it."""
    from robust_options.envs import make

    task, axes = parse_spec(spec)
    nominal = make(task).default_params if nominal is None else nominal
    names = list(axes)
    values = {n: list(v) for n, v in grid(nominal, **axes).values.items()}  # checks the fields
    centre = [float(getattr(nominal, n)) for n in names]
    if not any(np.allclose(c, centre) for c in zip(*values.values(), strict=True)):
        values = {n: [x, *values[n]] for n, x in zip(names, centre, strict=True)}
    provenance = {"kind": "spec", "spec": spec, "nominal_included": True}
    return task, UncertaintySet(nominal, values, provenance)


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
    from robust_options.envs import TASKS  # the package's registry; it imports this module

    try:
        task = TASKS[env_name]
    except KeyError:
        raise ValueError(
            f"no paper uncertainty set for {env_name!r}; choose one of {sorted(TASKS)}"
        ) from None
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
    reaches the ends (seed 0's five lengths stop at 3.81 m), so this set is the one that
    covers the range a robustness claim is about. The nominal value is not repeated when
    it lies on the grid.
    """
    from robust_options.envs import TASKS

    if env_name not in TASKS:
        raise ValueError(f"no paper range for {env_name!r}; choose one of {sorted(TASKS)}")
    if num_models < 1:
        raise ValueError(f"num_models must be an integer >= 1, got {num_models!r}")
    task = TASKS[env_name]
    nominal = task.params_type() if nominal is None else nominal
    centre = float(getattr(nominal, task.field))
    spaced = np.round(np.linspace(*task.range, num_models), 6)
    values = [centre, *(v for v in spaced.tolist() if not np.isclose(v, centre))]
    provenance = {"kind": "even", "range": list(task.range), "nominal_included": True}
    return UncertaintySet(nominal, {task.field: values}, provenance)
