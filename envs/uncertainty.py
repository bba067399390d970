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

A :class:`Box` is a continuous set: a range per field over any of a task's params fields
(:func:`box`, :func:`box_from_spec` for ``"TASK:field=lo:hi,..."``, :func:`paper_box`),
validated like the finite sets and saved and loaded the same way (:func:`load` reads
either kind, by the JSON's ``"kind"``). Its worst case is searched, not enumerated.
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
        with open(path, "x") as f:
            json.dump(self.to_dict(), f, indent=2)

    def __repr__(self) -> str:
        shown = {k: np.round(v, 4).tolist() for k, v in self.values.items()}
        return f"UncertaintySet({type(self.nominal).__name__}, {self.num_models} models, {shown})"


def _params_type(data: Mapping[str, Any]) -> type:
    """The params type named by a saved set, among the registered environments'
    (``envs.REGISTRY``), so register a custom task first."""
    from robust_options.envs import REGISTRY

    known = {env.params_type.__name__: env.params_type for env in REGISTRY.values()}
    try:
        return known[data["params_type"]]
    except KeyError:
        raise ValueError(
            f"unknown params_type {data.get('params_type')!r}; expected one of {sorted(known)} "
            "(a custom task's params are known once envs.register has run)"
        ) from None


def from_dict(data: Mapping[str, Any]) -> UncertaintySet | Box:
    """Inverse of :meth:`UncertaintySet.to_dict` and of :meth:`Box.to_dict`: a box when
    ``data["kind"]`` is ``"box"``, else a finite set."""
    if data.get("kind") == "box":
        return box_from_dict(data)
    nominal = _params.from_dict(_params_type(data), data["nominal"])
    return UncertaintySet(nominal, data["values"], data.get("provenance", {}))


def load(path: str | os.PathLike) -> UncertaintySet | Box:
    """Reads a set written by :meth:`UncertaintySet.save` or :meth:`Box.save`."""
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


def _saved_set_spec(spec: str) -> tuple[str, str] | None:
    """``"TASK=PATH.json"`` or ``"TASK={...}"`` -> ``(TASK, PATH or JSON text)``, else None."""
    task, eq, rest = spec.partition("=")
    if not eq or ":" in task:
        return None
    return task, rest


def inline_spec(spec: str) -> str:
    """A ``"TASK=PATH.json"`` spec with the file's set written into it (``"TASK={...}"``),
    so that a config holding it does not depend on the file; other specs unchanged."""
    saved = _saved_set_spec(spec)
    if saved is None or saved[1].lstrip().startswith("{"):
        return spec
    task, path = saved
    try:
        with open(path) as f:
            data = json.load(f)
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"cannot read the set file {path!r} of {spec!r}: {err}") from None
    return f"{task}={json.dumps(data, separators=(',', ':'), sort_keys=True)}"


def _from_saved(task: str, spec: str) -> tuple[str, UncertaintySet]:
    from robust_options.envs import make

    try:
        model_set = from_dict(json.loads(inline_spec(spec).partition("=")[2]))
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        raise ValueError(f"{spec[:80]!r} does not hold a saved uncertainty set: {err}") from None
    expected = make(task).params_type
    if not isinstance(model_set.nominal, expected):
        raise ValueError(
            f"the set given for {task} holds {type(model_set.nominal).__name__} models, "
            f"not {expected.__name__}"
        )
    return task, model_set


def from_spec(spec: str, nominal: Any = None) -> tuple[str, UncertaintySet]:
    """A task's set from a spec, one of:

    * ``"TASK:field=v1/v2/..."`` (or ``lo:hi:n``; several fields: their product), with the
      nominal model (``nominal``, else the task's default) first when the grid lacks it;
    * ``"TASK=PATH.json"``: a set saved by :meth:`UncertaintySet.save` (a run's
      ``uncertainty/TASK.json``), exactly as saved, its own nominal included;
    * ``"TASK={...}"``: the same JSON inline (:func:`inline_spec`).
    """
    from robust_options.envs import REGISTRY, make

    saved = _saved_set_spec(spec)
    if saved is not None:
        if saved[0] not in REGISTRY:
            raise ValueError(f"{spec[:80]!r}: unknown task {saved[0]!r}; one of {sorted(REGISTRY)}")
        return _from_saved(saved[0], spec)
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


# --- Continuous sets: boxes -------------------------------------------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class Box:
    """A continuous set: every model with ``lows[i] <= field_i <= highs[i]`` for each of the
    ``fields`` and the ``nominal`` model's values elsewhere (an axis-aligned box, N-D).

    A box holds infinitely many models, so its worst case is searched, not enumerated
    (DESIGN.md): the audit (:mod:`robust_options.audit`) searches it in the unit cube
    ``[0, 1]^d`` (:meth:`from_unit`), a projected-gradient inner minimum steps and
    :meth:`project`s in the fields' own units. Every model of a box is physical: the
    params checks are per field and monotone (``> 0``, ``>= 0``), so a box whose lowest
    and highest corners pass them holds only valid models; these corners are built with
    ``nominal.replace`` on construction, whose ``ValueError`` names a bad field.

    Attributes:
      nominal: the (unbatched) model whose other fields every model of the box shares.
      fields: the varied fields, in the order of the box's coordinates.
      lows, highs: ``(d,)`` float64 arrays, the bounds of each field (``lows < highs``).
      provenance: how the box was made (a spec, a task's range).
    """

    nominal: Any
    fields: tuple[str, ...]
    lows: np.ndarray
    highs: np.ndarray
    provenance: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        fields = tuple(self.fields)
        if not fields:
            raise ValueError("a box needs at least one varied field")
        if len(set(fields)) != len(fields):
            raise ValueError(f"a box's fields must be distinct, got {list(fields)}")
        kinds = {f.name: f for f in dataclasses.fields(self.nominal)}
        traced = _params.traced_fields(self.nominal)
        for name in fields:
            if name not in traced:
                raise ValueError(
                    f"{type(self.nominal).__name__} has no traced field {name!r}; "
                    f"fields that can vary are {list(traced)}"
                )
            meta = kinds[name].metadata
            if meta["vector"] or meta["dtype"] != "float":
                raise ValueError(
                    f"{type(self.nominal).__name__}.{name} is not a real scalar; "
                    "a box varies real scalar fields"
                )
        lows, highs = (np.asarray(b, np.float64).reshape(-1) for b in (self.lows, self.highs))
        if lows.shape != (len(fields),) or highs.shape != (len(fields),):
            raise ValueError(
                f"a box over {list(fields)} needs one low and one high per field, "
                f"got lows {lows.tolist()} and highs {highs.tolist()}"
            )
        for name, lo, hi in zip(fields, lows, highs, strict=True):
            if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
                raise ValueError(
                    f"the range of {name!r} must be finite with low < high, got [{lo}, {hi}]"
                )
        for corner in (lows, highs):  # raises naming a non-physical field
            self.nominal.replace(**dict(zip(fields, corner.tolist(), strict=True)))
        object.__setattr__(self, "fields", fields)
        object.__setattr__(self, "lows", lows)
        object.__setattr__(self, "highs", highs)

    @property
    def dims(self) -> int:
        """The number of varied fields ``d``."""
        return len(self.fields)

    @property
    def bounds(self) -> dict[str, tuple[float, float]]:
        """Field -> ``(low, high)``."""
        columns = zip(self.fields, self.lows, self.highs, strict=True)
        return {n: (float(lo), float(hi)) for n, lo, hi in columns}

    def params_at(self, values: Any) -> Any:
        """Batched params of the models whose varied fields take ``values`` (``(n, d)``, in
        :attr:`fields` order) and the nominal's values elsewhere; leading axis = models.

        Built by unflattening the params pytree, so it works under ``jit`` and ``vmap``
        (values traced) and on the host alike; it does not check the values, which is
        :meth:`project`'s and the caller's job (inside the box every model is physical).
        """
        values = jnp.asarray(values)
        n = values.shape[0]
        batched = jax.tree.map(lambda x: jnp.broadcast_to(x, (n, *jnp.shape(x))), self.nominal)
        return _with_leaves(batched, {name: values[:, i] for i, name in enumerate(self.fields)})

    def values_of(self, params: Any) -> jax.Array:
        """The varied fields of (batched or single) ``params``, stacked on a last axis."""
        return jnp.stack([jnp.asarray(getattr(params, n)) for n in self.fields], axis=-1)

    def from_unit(self, u: Any) -> jax.Array:
        """Values ``lows + clip(u, 0, 1) * (highs - lows)`` of unit coordinates ``u``
        (``(..., d)``): the unit cube maps onto the box, a point outside it onto the
        box's nearest face (the clip is the Euclidean projection onto the cube)."""
        lows, highs = jnp.asarray(self.lows), jnp.asarray(self.highs)
        return lows + jnp.clip(jnp.asarray(u), 0.0, 1.0) * (highs - lows)

    def to_unit(self, values: Any) -> jax.Array:
        """Inverse of :meth:`from_unit` on the box: ``(values - lows) / (highs - lows)``."""
        lows, highs = jnp.asarray(self.lows), jnp.asarray(self.highs)
        return (jnp.asarray(values) - lows) / (highs - lows)

    def project(self, params: Any) -> Any:
        """``params`` (batched or single) with each varied field clipped into its range:
        the Euclidean projection onto the box, the step after a gradient step."""
        return _with_leaves(
            params,
            {
                n: jnp.clip(getattr(params, n), lo, hi)
                for n, lo, hi in zip(self.fields, self.lows, self.highs, strict=True)
            },
        )

    def contains(self, params: Any) -> jax.Array:
        """Whether each model of (batched or single) ``params`` lies in the box."""
        v = self.values_of(params)
        lows, highs = jnp.asarray(self.lows, v.dtype), jnp.asarray(self.highs, v.dtype)
        return jnp.all((v >= lows) & (v <= highs), axis=-1)

    def sample(self, key: jax.Array, num_models: int) -> Any:
        """``num_models`` models drawn uniformly from the box, as batched params (jittable;
        the same key gives the same models)."""
        u = jax.random.uniform(key, (num_models, self.dims))
        return self.params_at(self.from_unit(u))

    def vertices(self) -> UncertaintySet:
        """The box's ``2^d`` corners as a finite set (the first varies slowest)."""
        corners = np.array(list(itertools.product((0.0, 1.0), repeat=self.dims)))
        values = self.lows + corners * (self.highs - self.lows)
        provenance = {"kind": "box-vertices", "box": self.bounds}
        columns = dict(zip(self.fields, values.T, strict=True))
        return UncertaintySet(self.nominal, columns, provenance)

    def grid(self, points_per_axis: int) -> UncertaintySet:
        """The product grid of ``points_per_axis`` evenly spaced values per field, ends
        included (``points_per_axis ** d`` models): the grid a benchmark would audit."""
        if points_per_axis < 2:
            raise ValueError(f"a box's grid needs >= 2 points per axis, got {points_per_axis}")
        axes = {
            n: np.linspace(lo, hi, points_per_axis).tolist()
            for n, lo, hi in zip(self.fields, self.lows, self.highs, strict=True)
        }
        return grid(self.nominal, **axes)

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": "box",
            "params_type": type(self.nominal).__name__,
            "nominal": _params.to_dict(self.nominal),
            "bounds": {n: [lo, hi] for n, (lo, hi) in self.bounds.items()},
            "provenance": dict(self.provenance),
        }

    def save(self, path: str | os.PathLike) -> None:
        """Writes the box as JSON; refuses to overwrite an existing file."""
        with open(path, "x") as f:
            json.dump(self.to_dict(), f, indent=2)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Box):
            return NotImplemented
        return (
            self.fields == other.fields
            and np.array_equal(self.lows, other.lows)
            and np.array_equal(self.highs, other.highs)
            and self.nominal == other.nominal
        )

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        shown = ", ".join(f"{n}=[{lo:g}, {hi:g}]" for n, (lo, hi) in self.bounds.items())
        return f"Box({type(self.nominal).__name__}, {shown})"


def _with_leaves(params: Any, values: Mapping[str, Any]) -> Any:
    """``params`` with the leaves of the fields in ``values`` replaced (cast to each leaf's
    dtype), by unflattening: no host-side checks, so it works on traced and batched params."""
    names = _params.traced_fields(params)
    leaves, treedef = jax.tree.flatten(params)
    return jax.tree.unflatten(
        treedef,
        [
            jnp.asarray(values[n]).astype(leaf.dtype) if n in values else leaf
            for n, leaf in zip(names, leaves, strict=True)
        ],
    )


def box(nominal: Any, **bounds: tuple[float, float]) -> Box:
    """The box ``field=(low, high)`` for each field given, around ``nominal``."""
    for name, b in bounds.items():
        if np.ndim(b) != 1 or len(b) != 2:
            raise ValueError(f"the range of {name!r} must be (low, high), got {b!r}")
    lows = [float(b[0]) for b in bounds.values()]
    highs = [float(b[1]) for b in bounds.values()]
    return Box(nominal, tuple(bounds), np.array(lows), np.array(highs), {"kind": "box"})


def box_from_dict(data: Mapping[str, Any]) -> Box:
    """Inverse of :meth:`Box.to_dict`."""
    nominal = _params.from_dict(_params_type(data), data["nominal"])
    bounds = {n: tuple(b) for n, b in data["bounds"].items()}
    made = box(nominal, **bounds)
    return dataclasses.replace(made, provenance=data.get("provenance", {}))


def parse_box_spec(spec: str) -> tuple[str, dict[str, tuple[float, float]]]:
    """``"TASK:field=lo:hi[,field=lo:hi...]"`` -> ``(task, {field: (lo, hi)})``, the
    syntax of ``eval_sweep.py --attack``; ``lo~hi`` is read the same, the form that
    ``--uncertainty`` takes (where ``lo:hi:n`` is a grid)."""
    from robust_options.envs import REGISTRY

    task, sep, axes_text = spec.partition(":")
    if not sep or task not in REGISTRY:
        raise ValueError(
            f"{spec!r} must look like 'TASK:field=lo:hi' with TASK one of {sorted(REGISTRY)}"
        )
    bounds: dict[str, tuple[float, float]] = {}
    for axis in axes_text.split(","):
        name, eq, text = axis.partition("=")
        parts = text.replace("~", ":").split(":")
        if not eq or not name or len(parts) != 2:
            raise ValueError(f"axis {axis!r} of {spec!r} must look like 'field=lo:hi'")
        if name in bounds:
            raise ValueError(f"field {name!r} appears twice in {spec!r}")
        try:
            bounds[name] = (float(parts[0]), float(parts[1]))
        except ValueError as err:
            raise ValueError(f"cannot read the range {text!r} of {name!r}") from err
    return task, bounds


def box_from_spec(spec: str, nominal: Any = None) -> tuple[str, Box]:
    """A task's box from ``"TASK:field=lo:hi,..."`` around ``nominal`` (default: the
    task's default params)."""
    from robust_options.envs import make

    task, bounds = parse_box_spec(spec)
    nominal = make(task).default_params if nominal is None else nominal
    made = box(nominal, **bounds)
    return task, dataclasses.replace(made, provenance={"kind": "spec", "spec": spec})


def paper_box(env_name: str, nominal: Any = None) -> Box:
    """The paper's range of a task's uncertain field (``envs.TASKS[env_name].range``) as
    a 1-D box."""
    from robust_options.envs import TASKS

    if env_name not in TASKS:
        raise ValueError(f"no paper range for {env_name!r}; choose one of {sorted(TASKS)}")
    task = TASKS[env_name]
    nominal = task.params_type() if nominal is None else nominal
    made = box(nominal, **{task.field: task.range})
    return dataclasses.replace(made, provenance={"kind": "paper", "task": env_name})
