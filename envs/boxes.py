"""Continuous uncertainty sets: boxes, a range per field over some of a task's params.

A :class:`Box` holds every model with ``lows[i] <= field_i <= highs[i]`` for each of its
fields and the nominal model's values elsewhere. It holds infinitely many models, so its
worst case is searched, not enumerated: the robust target's inner minimum
(:func:`robust_options.robust.box_inner_min`) and the audit (:mod:`robust_options.audit`)
both search it in the unit cube ``[0, 1]^d``, the coordinates that make a step a fraction
of each field's width whatever its unit. The map between the cube and the fields' values
lives on the box, in one place: :meth:`Box.from_unit`, :meth:`Box.to_unit`,
:meth:`Box.at_unit` (traced) and :meth:`Box.values_at_unit` (on the host).

Build one with :func:`box`, :func:`paper_box` or the spec grammar
(:func:`robust_options.envs.specs.box_from_spec`, ``"TASK:field=lo~hi,..."``). A box saves
and loads like a finite set (``"kind": "box"``). A deep agent holds a box as
:func:`held_points`, a finite set of its points that remembers the box (:func:`box_of`).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from robust_options import robust
from robust_options.envs import _params
from robust_options.envs.registry import task_spec
from robust_options.envs.sets import READERS, UncertaintySet, save_json, saved_params_type


@dataclasses.dataclass(frozen=True, eq=False)
class Box:
    """A continuous set: every model with ``lows[i] <= field_i <= highs[i]`` for each of the
    ``fields`` and the ``nominal`` model's values elsewhere (an axis-aligned box, N-D).

    Every model of a box is physical: the params checks are per field and monotone
    (``> 0``, ``>= 0``), so a box whose lowest and highest corners pass them holds only
    valid models; these corners are built with ``nominal.replace`` on construction, whose
    ``ValueError`` names a bad field.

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

    def from_unit(self, u: Any) -> jax.Array:
        """Values ``lows + clip(u, 0, 1) (highs - lows)`` of unit coordinates ``u``
        (``(..., d)``, traceable): the unit cube maps onto the box, a point outside it onto
        the box's nearest face (the clip is the Euclidean projection onto the cube)."""
        lows, highs = jnp.asarray(self.lows), jnp.asarray(self.highs)
        return lows + jnp.clip(jnp.asarray(u), 0.0, 1.0) * (highs - lows)

    def to_unit(self, values: Any) -> np.ndarray:
        """Unit coordinates ``(values - lows) / (highs - lows)`` of values in the fields'
        units (``(..., d)``), on the host in float64, so that a box's ends map exactly
        onto 0 and 1: the inverse of :meth:`from_unit` on the box."""
        return (np.asarray(values, np.float64) - self.lows) / (self.highs - self.lows)

    def values_at_unit(self, u: Any) -> np.ndarray:
        """:meth:`from_unit` on the host: float64 ``u`` in, the values rounded through the
        params' float32 out, so that the values a search reports are exactly those of
        the models :meth:`params_at` builds from them."""
        return _host_values(self, u).astype(np.float32).astype(np.float64)

    def params_at(self, values: Any) -> Any:
        """The params of the models whose varied fields take ``values`` (``(..., d)``, in
        :attr:`fields` order) and the nominal's values elsewhere: unbatched for one point
        ``(d,)``, else with the leading axes of ``values``.

        Built by unflattening the params pytree, so it works under ``jit``, ``vmap`` and
        ``grad`` (values traced) and on the host alike; it does not check the values
        (inside the box every model is physical).
        """
        values = jnp.asarray(values)
        batch = values.shape[:-1]
        leaves, treedef = jax.tree.flatten(self.nominal)
        names = _params.traced_fields(self.nominal)
        columns = {name: values[..., i] for i, name in enumerate(self.fields)}
        return jax.tree.unflatten(
            treedef,
            [
                columns[n].astype(leaf.dtype)
                if n in columns
                else jnp.broadcast_to(leaf, (*batch, *jnp.shape(leaf)))
                for n, leaf in zip(names, leaves, strict=True)
            ],
        )

    def at_unit(self, u: Any) -> Any:
        """The params at unit coordinates ``u`` (``(..., d)``): :meth:`params_at` of
        :meth:`from_unit`, traceable (the robust min descends on ``u`` by ``jax.grad``)."""
        return self.params_at(self.from_unit(u))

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
        save_json(self.to_dict(), path)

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


def face_biased_units(key: jax.Array, n: int, dims: int) -> jax.Array:
    """``(n, dims)`` points of the unit cube ``[0, 1]^d``: each coordinate uniform or, with
    probability 1/2, snapped to its nearer end (never every one: not a vertex).

    Half the mass on the box's faces and edges: the worst model of monotone physics often
    sits on them (a heavy cart, a weak push) in an interior band of another field, a
    region of a tiny share of the box's volume, which uniform draws seldom land in. In 1-D
    every draw is uniform. The audit explores with these, and so does the in-training
    adversary."""
    uniform_key, snap_key = jax.random.split(key)
    unit = jax.random.uniform(uniform_key, (n, dims))
    snap = jax.random.bernoulli(snap_key, 0.5, (n, dims))
    snap &= ~snap.all(axis=1, keepdims=True)
    return jnp.where(snap, jnp.round(unit), unit)


def _host_values(made: Box, u: Any) -> np.ndarray:
    """:meth:`Box.from_unit` in float64 numpy, unrounded."""
    return made.lows + np.clip(np.asarray(u, np.float64), 0.0, 1.0) * (made.highs - made.lows)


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
    nominal = _params.from_dict(saved_params_type(data), data["nominal"])
    bounds = {n: tuple(b) for n, b in data["bounds"].items()}
    made = box(nominal, **bounds)
    return dataclasses.replace(made, provenance=data.get("provenance", {}))


READERS["box"] = box_from_dict  # sets.load reads a saved box


def paper_box(env_name: str, nominal: Any = None) -> Box:
    """A task's default box around ``nominal`` (default: the task's default params).

    The task's own box (``envs.TASKS[env_name].box``, Pendulum's mass x length) when it
    declares one, else the paper's range of its uncertain field
    (``envs.TASKS[env_name].range``, CartPole's and Acrobot's) as a 1-D box."""
    task = task_spec(env_name, "paper range")
    nominal = task.params_type() if nominal is None else nominal
    bounds = {name: (low, high) for name, low, high in task.box} or {task.field: task.range}
    made = box(nominal, **bounds)
    return dataclasses.replace(made, provenance={"kind": "paper", "task": env_name})


def held_points(made: Box, samples: int, seed: int) -> UncertaintySet:
    """The finite set a deep agent holds for a box: the box's vertices (at most 16), its
    centre and ``samples`` seeded uniform points (:func:`robust_options.robust.box_starts`),
    with the box's bounds in its provenance (:func:`box_of`).

    A box's models cannot be enumerated, but acting on ``min_omega Q(s, a, omega)``
    (the episode-static agent), drawing an episode's model (the randomised natures) and
    saving the run's set need a finite one: these points. The targets use the box itself:
    the robust min searches it from these points (never above their min), the
    per-model target draws ``omega`` uniformly from it. The vertices span the box, so
    ``omega``, each field scaled over the set, is the point's unit coordinates.
    """
    unit = robust.box_starts(made.dims, samples, seed=seed).astype(np.float64)
    values = _host_values(made, unit)  # float64: the points' values exactly, unrounded
    provenance = {
        "kind": "box-points",
        "box": {n: list(b) for n, b in made.bounds.items()},
        "samples": samples,
        "seed": seed,
        "made": dict(made.provenance),
    }
    return UncertaintySet(made.nominal, dict(zip(made.fields, values.T, strict=True)), provenance)


def box_of(model_set: UncertaintySet) -> Box | None:
    """The box a set of :func:`held_points` stands for (``None`` for another set)."""
    if model_set.provenance.get("kind") != "box-points":
        return None
    bounds = {n: tuple(b) for n, b in model_set.provenance["box"].items()}
    return box(model_set.nominal, **bounds)
