"""Validated, frozen parameter dataclasses that are JAX pytrees.

A transition model is a pytree of physical parameters (the idea README.md opens with).
This module gives the decorator the environments use to declare one:

* every non-static field is a pytree leaf, so params can be passed to ``jit`` and
  ``vmap``-ped like any array (a robust backup is ``vmap`` over a batch of params);
* values given on the host are converted to arrays of one fixed dtype, so changing a
  value never retraces a jitted function;
* construction on the host (``Params(...)``, ``params.replace(...)``) validates every
  field and raises a ``ValueError`` that names the field and the bad value; it builds *one*
  model, so a field given a batch of values (``length=[1.0, 2.0]``) is refused with its
  shape. A batch of models (leading axis = models) is built by :func:`batched`, which
  :class:`robust_options.envs.sets.UncertaintySet` uses, and is consumed by ``vmap``;
* values traced inside ``jit`` / ``vmap`` cannot be checked on the host: :func:`satisfied`
  states the same declared checks as JAX booleans, for the checked mode
  (:mod:`robust_options.envs.checked_mode`).

Why not ``flax.struct.dataclass``: it unflattens pytrees by calling ``__init__``, so any
check in ``__post_init__`` would also run on ``jax.tree.map(lambda _: 0, params)`` (an
``in_axes`` spec) and on tracers. Here unflattening bypasses ``__init__``: only values a
person builds are checked.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
import numpy as np

from robust_options.envs.tasks import GRID_DECIMALS

T = TypeVar("T")

# Operators only, so that each check applies to numpy arrays on the host and to JAX arrays
# (tracers included) in the checked mode; finiteness is checked separately in both.
_CHECKS: dict[str, Callable[[Any], Any]] = {
    "positive": lambda v: v > 0,
    "nonnegative": lambda v: v >= 0,
    "finite": lambda v: v == v,  # no bound beyond finiteness (false only for NaN)
}
_CHECK_WORDS = {"positive": "> 0", "nonnegative": ">= 0", "finite": "finite"}


def param(
    default: Any,
    *,
    check: str = "finite",
    dtype: str = "float",
    vector: bool = False,
    doc: str = "",
) -> Any:
    """Declares a traced parameter field.

    Args:
      default: the nominal value.
      check: ``"positive"``, ``"nonnegative"`` or ``"finite"`` (all values are also
        required to be finite).
      dtype: ``"float"`` (JAX's default float) or ``"int"`` (int32).
      vector: the field is a 1-D array per model (e.g. Acrobot's torque per action).
      doc: what the field means, with its unit.
    """
    if check not in _CHECKS:
        raise ValueError(f"unknown check {check!r}; expected one of {sorted(_CHECKS)}")
    metadata = {"check": check, "dtype": dtype, "vector": vector, "doc": doc}
    if vector:
        return dataclasses.field(default_factory=lambda: tuple(default), metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def static(default: Any, *, choices: tuple[str, ...], doc: str = "") -> Any:
    """Declares a static (non-traced) field: part of the treedef; changing it retraces."""
    return dataclasses.field(
        default=default, metadata={"static": True, "choices": choices, "doc": doc}
    )


def _is_static(f: dataclasses.Field) -> bool:
    return bool(f.metadata.get("static", False))


def traced_fields(cls_or_obj: Any) -> tuple[str, ...]:
    """Names of the fields that are pytree leaves (can be traced and vmapped)."""
    return tuple(f.name for f in dataclasses.fields(cls_or_obj) if not _is_static(f))


def static_fields(cls_or_obj: Any) -> tuple[str, ...]:
    """Names of the static fields (part of the treedef)."""
    return tuple(f.name for f in dataclasses.fields(cls_or_obj) if _is_static(f))


def _is_concrete(value: Any) -> bool:
    return not isinstance(value, jax.core.Tracer)


def requirement(f: dataclasses.Field) -> str:
    """What a traced field's values must be, in words (``"> 0 and finite"``)."""
    kind = "an integer " if f.metadata["dtype"] == "int" else ""
    return f"{kind}{_CHECK_WORDS[f.metadata['check']]} and finite"


def _model_ndim(f: dataclasses.Field) -> int:
    """Dimensions of one model's value: 1 for a ``vector`` field, else 0 (a scalar)."""
    return 1 if f.metadata["vector"] else 0


def _convert_and_check(cls_name: str, f: dataclasses.Field, value: Any, batch_ndim: int = 0) -> Any:
    """Returns ``value`` as an array of the field's dtype; raises on a bad value.

    ``batch_ndim`` is the number of leading model axes the value must have: 0 for one model
    (the constructor and ``replace``), 1 for :func:`batched`.
    """
    meta = f.metadata
    if meta.get("static"):
        if value not in meta["choices"]:
            raise ValueError(f"{cls_name}.{f.name} must be one of {meta['choices']}, got {value!r}")
        return value
    if not _is_concrete(value):
        return value  # traced inside jit/vmap: checked where it was built, or by checked_mode
    dtype = jnp.int32 if meta["dtype"] == "int" else jnp.result_type(float)
    try:
        host = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{cls_name}.{f.name} must be numeric, got {value!r}") from err
    expected = batch_ndim + _model_ndim(f)
    if batch_ndim and host.ndim != expected:
        raise ValueError(
            f"{cls_name}.{f.name} must hold one value per model ({expected}-d), "
            f"got shape {host.shape}"
        )
    if host.ndim > expected:
        what = "a 1-d list" if meta["vector"] else "a scalar"
        raise ValueError(
            f"{cls_name}.{f.name} must hold one model's value ({what}), got shape "
            f"{host.shape}; batches of models go through robust_options.envs.sets "
            "(uncertainty sets: vmap over params)"
        )
    if meta["vector"] and (host.ndim < expected or host.shape[-1] == 0):
        raise ValueError(f"{cls_name}.{f.name} must be a non-empty list, got {value!r}")
    bad = ~np.isfinite(host) | ~_CHECKS[meta["check"]](np.nan_to_num(host))
    if meta["dtype"] == "int":
        bad |= np.isfinite(host) & (host != np.round(host))
    if bad.any():
        offending = host[bad] if host.ndim else host
        shown = np.unique(offending)[:5].tolist() if host.ndim else float(host)
        raise ValueError(f"{cls_name}.{f.name} must be {requirement(f)}, got {shown}")
    return jnp.asarray(value, dtype=dtype)


def satisfied(params: Any) -> dict[str, jax.Array]:
    """Per traced field, whether all its values meet the field's declared check.

    The host checks of :func:`_convert_and_check` (finite, the field's ``check``, integral
    for an ``int`` field) written as JAX booleans, so that they also apply to traced
    values, which the host never sees; a batched field is reduced over all its entries.
    The checked mode (:mod:`robust_options.envs.checked_mode`) asserts them under ``jit``.
    """
    out = {}
    for f in dataclasses.fields(params):
        if _is_static(f):
            continue
        v = jnp.asarray(getattr(params, f.name))
        ok = jnp.isfinite(v) & _CHECKS[f.metadata["check"]](v)
        if f.metadata["dtype"] == "int":
            ok &= v == jnp.round(v)
        out[f.name] = jnp.all(ok)
    return out


def batched(nominal: T, num_models: int, **values: Any) -> T:
    """``num_models`` models as one params pytree with a leading model axis.

    Every field of ``nominal`` is broadcast to ``(num_models, ...)``; each field in
    ``values`` takes one entry per model instead (shape ``(num_models,)``, or
    ``(num_models, k)`` for a ``vector`` field such as Acrobot's torques), validated
    elementwise as the constructor validates one model. This is the one host-side way to
    build a batch, which the constructor and ``replace`` refuse (they build one model).

    Raises:
      ValueError: naming an unknown or static field, a value of the wrong shape, or a
        non-physical entry.
    """
    cls = type(nominal)
    if num_models < 1:
        raise ValueError(f"a batch needs num_models >= 1, got {num_models}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(traced_fields(cls)))
    if unknown:
        raise ValueError(
            f"{cls.__name__} has no traced field(s) {unknown}; fields that can vary are "
            f"{list(traced_fields(cls))}"
        )
    checked = {
        name: _convert_and_check(cls.__name__, fields[name], v, 1) for name, v in values.items()
    }
    for name, v in checked.items():
        if np.shape(v)[0] != num_models:
            raise ValueError(
                f"{cls.__name__}.{name} must hold {num_models} values (one per model), "
                f"got shape {np.shape(v)}"
            )
    broadcast = jax.tree.map(lambda x: jnp.broadcast_to(x, (num_models, *jnp.shape(x))), nominal)
    leaves = [checked.get(name, getattr(broadcast, name)) for name in traced_fields(cls)]
    return jax.tree.unflatten(jax.tree.structure(nominal), leaves)


def _show(value: Any) -> str:
    if isinstance(value, str) or not _is_concrete(value):
        return repr(value)
    return repr(np.round(np.asarray(value), GRID_DECIMALS).tolist())


def params_dataclass(cls: type[T]) -> type[T]:
    """Makes ``cls`` a frozen, validated dataclass registered as a JAX pytree.

    Fields declared with :func:`param` are leaves; fields declared with :func:`static`
    are auxiliary data. ``replace(**changes)`` returns a validated copy.
    """

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = _convert_and_check(cls.__name__, f, getattr(self, f.name))
            object.__setattr__(self, f.name, value)

    cls.__post_init__ = __post_init__  # before the dataclass transform, which wires it in
    cls = dataclasses.dataclass(frozen=True, eq=False)(cls)
    leaves = traced_fields(cls)
    statics = static_fields(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}

    def flatten_with_keys(obj):
        children = [(jax.tree_util.GetAttrKey(n), getattr(obj, n)) for n in leaves]
        return children, tuple(getattr(obj, n) for n in statics)

    def flatten(obj):
        return [getattr(obj, n) for n in leaves], tuple(getattr(obj, n) for n in statics)

    def unflatten(aux, children):
        obj = object.__new__(cls)
        for name, value in zip(leaves, children, strict=True):
            object.__setattr__(obj, name, value)
        for name, value in zip(statics, aux, strict=True):
            object.__setattr__(obj, name, value)
        return obj

    def replace(self, **changes):
        """Returns a copy with ``changes`` applied, each validated as one model's value.

        Only the changed fields are checked: the others were checked when ``self`` was
        built, or ``self`` is a batch from :func:`batched` or a tree map, whose fields
        the single-model checks would refuse.
        """
        unknown = sorted(set(changes) - set(fields))
        if unknown:
            raise ValueError(
                f"{cls.__name__} has no field(s) {unknown}; fields are {sorted(fields)}"
            )
        checked = {n: _convert_and_check(cls.__name__, fields[n], v) for n, v in changes.items()}
        obj = object.__new__(cls)
        for name in fields:
            object.__setattr__(obj, name, checked.get(name, getattr(self, name)))
        return obj

    def __repr__(self) -> str:
        shown = ", ".join(f"{n}={_show(getattr(self, n))}" for n in fields)
        return f"{cls.__name__}({shown})"

    def __eq__(self, other: object) -> bool:
        """Same type, same static fields and equal values in every leaf (host-side)."""
        if type(other) is not type(self):
            return NotImplemented
        same_static = all(getattr(self, n) == getattr(other, n) for n in statics)
        return same_static and all(
            np.array_equal(np.asarray(getattr(self, n)), np.asarray(getattr(other, n)))
            for n in leaves
        )

    cls.replace = replace
    cls.__repr__ = __repr__
    cls.__eq__ = __eq__
    cls.__hash__ = None  # array-valued: equal params need not hash alike
    jax.tree_util.register_pytree_with_keys(cls, flatten_with_keys, unflatten, flatten)
    return cls


def to_dict(params: Any) -> dict[str, Any]:
    """JSON-ready dict of every field (arrays as nested lists)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(params):
        value = getattr(params, f.name)
        out[f.name] = value if _is_static(f) else np.asarray(value).tolist()
    return out


def from_dict(cls: type[T], data: dict[str, Any]) -> T:
    """Inverse of :func:`to_dict`; validates like the constructor."""
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{cls.__name__} has no field(s) {unknown}; fields are {sorted(names)}")
    return cls(**data)


def field_docs(cls: Any) -> dict[str, str]:
    """Each field's documentation string, for help texts and tables."""
    return {f.name: f.metadata.get("doc", "") for f in dataclasses.fields(cls)}


__all__ = [
    "batched",
    "field_docs",
    "from_dict",
    "param",
    "params_dataclass",
    "requirement",
    "satisfied",
    "static",
    "static_fields",
    "to_dict",
    "traced_fields",
]
