"""The spec grammar: one text syntax for every flag that names a set of models.

:data:`GRAMMAR` is the whole of it, and the command lines' help and errors quote it:

* ``TASK:field=lo~hi[,field=lo~hi...]`` is a box, a continuous set
  (:class:`~robust_options.envs.boxes.Box`);
* ``TASK:field=lo:hi:n`` (``n`` evenly spaced values, ends included) and
  ``TASK:field=v1/v2/...`` are grids, finite sets; several fields make their product,
  with the nominal model added first where the grid lacks it;
* ``TASK=FILE.json`` is a saved set or box (a run's ``uncertainty/TASK.json``), and
  ``TASK={...}`` the same JSON inline (:func:`inline_spec`).

``eval_sweep.py --attack`` once read ``lo:hi`` as a box, which here is a grid missing its
``n``; :func:`attack_box` still reads it there, with a deprecation warning.
:func:`sets_for` builds every task's set of a run, from its specs or by a default kind.
"""

from __future__ import annotations

import dataclasses
import json
import warnings
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np

from robust_options.envs.boxes import Box, box, box_of, held_points
from robust_options.envs.registry import REGISTRY, make
from robust_options.envs.sets import UncertaintySet, even_set, from_dict, grid, paper_set
from robust_options.envs.tasks import GRID_DECIMALS

GRAMMAR = (
    "'TASK:field=lo~hi[,field=lo~hi]' is a box (a continuous set); 'TASK:field=lo:hi:n' "
    "(n evenly spaced values) and 'TASK:field=v1/v2/...' are grids (several fields: their "
    "product, the nominal model added first if missing); 'TASK=FILE.json' is a saved set "
    "or box (e.g. a run's uncertainty/TASK.json)"
)
# How a task's set is made when no spec gives it: the paper's samples, or evenly spaced.
Kind = Literal["sampled", "even"]
KINDS: tuple[Kind, ...] = ("sampled", "even")


def _bad(spec: str, problem: str) -> ValueError:
    """The error for a spec that does not parse: the spec, what is wrong, the grammar."""
    return ValueError(f"{spec[:80]!r}: {problem}. A spec reads: {GRAMMAR}")


def _task_and_axes(spec: str, form: str) -> tuple[str, list[tuple[str, str]]]:
    """``"TASK:f=x,g=y"`` -> ``(TASK, [(f, x), (g, y)])``; ``form`` shows an axis."""
    task, sep, axes_text = spec.partition(":")
    if not sep or task not in REGISTRY:
        raise _bad(spec, f"it must look like 'TASK:{form}' with TASK one of {sorted(REGISTRY)}")
    axes = []
    for axis in axes_text.split(","):
        name, eq, text = axis.partition("=")
        if not eq or not name:
            raise _bad(spec, f"axis {axis!r} must look like {form!r}")
        axes.append((name, text))
    return task, axes


def _grid_values(spec: str, name: str, text: str) -> np.ndarray:
    """One axis of a grid spec: ``v1/v2/...`` as listed, ``lo:hi:n`` evenly spaced with
    ``lo < hi`` (as a box's ``lo~hi``), rounded to :data:`GRID_DECIMALS` decimals."""
    try:
        if "/" in text or ":" not in text:
            return np.array([float(v) for v in text.split("/")])
        lo, hi, n = text.split(":")
        spaced = np.round(np.linspace(float(lo), float(hi), int(n)), GRID_DECIMALS)
    except ValueError:
        raise _bad(spec, f"cannot read the values {text!r} of axis {name!r}") from None
    if float(lo) > float(hi):
        raise _bad(spec, f"{name}={text} runs from high to low: write {name}={hi}:{lo}:{n}")
    if float(lo) == float(hi):
        raise _bad(spec, f"{name}={text} has low = high: write {name}={lo} for one value")
    return spaced


def parse_spec(spec: str) -> tuple[str, dict[str, np.ndarray]]:
    """A grid spec ``"TASK:field=lo:hi:n[,field=v1/v2/...]"`` -> ``(task, {field: values})``.

    ``lo:hi:n`` is ``n`` evenly spaced values from ``lo`` up to ``hi`` (rounded to
    :data:`~robust_options.envs.tasks.GRID_DECIMALS` decimals); ``v1/v2/...`` an explicit
    list. The syntax of sweep grids and of a finite ``--uncertainty`` set.
    """
    task, pairs = _task_and_axes(spec, "field=lo:hi:n")
    axes: dict[str, np.ndarray] = {}
    for name, text in pairs:
        axes[name] = _grid_values(spec, name, text)
        if axes[name].size == 0:
            raise _bad(spec, f"axis {name!r} is empty")
    return task, axes


def parse_box_spec(spec: str) -> tuple[str, dict[str, tuple[float, float]]]:
    """A box spec ``"TASK:field=lo~hi[,field=lo~hi...]"`` -> ``(task, {field: (lo, hi)})``."""
    task, pairs = _task_and_axes(spec, "field=lo~hi")
    bounds: dict[str, tuple[float, float]] = {}
    for name, text in pairs:
        parts = text.split("~")
        if len(parts) != 2:
            raise _bad(spec, f"axis {f'{name}={text}'!r} must look like 'field=lo~hi'")
        if name in bounds:
            raise _bad(spec, f"field {name!r} appears twice")
        try:
            bounds[name] = (float(parts[0]), float(parts[1]))
        except ValueError:
            raise _bad(spec, f"cannot read the range {text!r} of {name!r}") from None
    return task, bounds


def box_from_spec(spec: str, nominal: Any = None) -> tuple[str, Box]:
    """A task's box from ``"TASK:field=lo~hi,..."`` around ``nominal`` (default: the
    task's default params)."""
    task, bounds = parse_box_spec(spec)
    nominal = make(task).default_params if nominal is None else nominal
    made = box(nominal, **bounds)
    return task, dataclasses.replace(made, provenance={"kind": "spec", "spec": spec})


def is_box_spec(spec: str) -> bool:
    """Whether ``spec`` reads ``"TASK:field=lo~hi[,field=lo~hi]"``, a box: every axis a
    range ``lo~hi``. Not ``lo:hi``: that is a grid ``lo:hi:n`` missing its ``n``, an
    error, not a silently continuous set."""
    _, sep, axes = spec.partition(":")
    return bool(sep) and all("~" in a.partition("=")[2] for a in axes.split(","))


def attack_box(spec: str) -> tuple[str, Box]:
    """The box of an ``eval_sweep.py --attack`` spec, ``"TASK:field=lo~hi,..."``.

    The old ``field=lo:hi`` (one colon, which the grammar reads as an incomplete grid) is
    still read as the box ``lo~hi``, with a ``FutureWarning`` naming the spec to write.
    """
    task, sep, axes_text = spec.partition(":")
    axes = axes_text.split(",")
    old = [a for a in axes if "~" not in a and a.partition("=")[2].count(":") == 1]
    if sep and old:
        spec = f"{task}:" + ",".join(a.replace(":", "~") if a in old else a for a in axes)
        warnings.warn(
            f"--attack: 'lo:hi' for a box is deprecated and will be refused; write {spec!r} "
            "('lo~hi' is a box in every spec, 'lo:hi:n' a grid)",
            FutureWarning,
            stacklevel=2,
        )
    return box_from_spec(spec)


def _saved_set_spec(spec: str) -> tuple[str, str] | None:
    """``"TASK=PATH.json"`` or ``"TASK={...}"`` -> ``(TASK, PATH or JSON text)``, else None."""
    task, eq, rest = spec.partition("=")
    if not eq or ":" in task:
        return None
    return task, rest


def is_file_spec(spec: str) -> bool:
    """Whether ``spec`` names a set file (``"TASK=PATH.json"``) that :func:`inline_spec`
    would read."""
    saved = _saved_set_spec(spec)
    return saved is not None and not saved[1].lstrip().startswith("{")


def inline_spec(spec: str) -> str:
    """A ``"TASK=PATH.json"`` spec with the file's set written into it (``"TASK={...}"``),
    so that a config holding it does not depend on the file; other specs unchanged."""
    if not is_file_spec(spec):
        return spec
    task, path = _saved_set_spec(spec)
    try:
        with open(path) as f:
            data = json.load(f)
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"cannot read the set file {path!r} of {spec!r}: {err}") from None
    return f"{task}={json.dumps(data, separators=(',', ':'), sort_keys=True)}"


def _from_saved(task: str, spec: str) -> tuple[str, UncertaintySet | Box]:
    """The set or box a ``"TASK=PATH.json"`` or ``"TASK={...}"`` spec holds, for ``task``."""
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


def from_spec(spec: str, nominal: Any = None) -> tuple[str, UncertaintySet | Box]:
    """A task's finite set (or saved box) from a spec, one of:

    * ``"TASK:field=v1/v2/..."`` (or ``lo:hi:n``; several fields: their product), with the
      nominal model (``nominal``, else the task's default) first when the grid lacks it;
    * ``"TASK=PATH.json"``: a set saved by :meth:`UncertaintySet.save` (a run's
      ``uncertainty/TASK.json``) or a box's ``save``, exactly as saved, its own nominal
      included;
    * ``"TASK={...}"``: the same JSON inline (:func:`inline_spec`).
    """
    saved = _saved_set_spec(spec)
    if saved is not None:
        if saved[0] not in REGISTRY:
            raise _bad(spec, f"unknown task {saved[0]!r}; one of {sorted(REGISTRY)}")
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


def set_from_spec(spec: str) -> tuple[str, UncertaintySet | Box]:
    """A task's set from any spec of the grammar: a box (:func:`is_box_spec`), else
    :func:`from_spec`'s (a saved set: a box, or the :func:`~.boxes.held_points` a
    box-trained run saved, which stand for their box)."""
    return box_from_spec(spec) if is_box_spec(spec) else from_spec(spec)


def config_spec(spec: str, name: str = "uncertainty") -> tuple[str, UncertaintySet | Box, bool]:
    """A spec as a config field ``name`` holds it: ``(task, its set or box, whether it
    stands for a box)`` (a box, or a box-trained run's saved points, :func:`~.boxes.box_of`).

    A config reads no file, so a ``TASK=FILE.json`` spec is refused here: inline it first
    (:func:`inline_spec`, as ``robust_options.config.prepare_overrides`` does).
    """
    if is_file_spec(spec):
        raise ValueError(
            f"{name} must be an inline spec: read Task=FILE.json first "
            f"(robust_options.config.prepare_overrides), got {spec!r}"
        )
    try:
        task, made = set_from_spec(spec)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} {spec!r} is not a valid set: {err}") from None
    return task, made, isinstance(made, Box) or box_of(made) is not None


def sets_for(
    tasks: Sequence[str],
    specs: Sequence[str],
    kind: Kind,
    num_models: int,
    seed: int,
    box_samples: int,
) -> tuple[UncertaintySet, ...]:
    """Each task's uncertainty set, in ``tasks``' order: its spec's if ``specs`` gives
    one (a box as its :func:`~.boxes.held_points`, ``box_samples`` of them drawn with
    ``seed``), else by ``kind``: ``"sampled"``, the paper's ``num_models`` draws with
    ``seed`` (:func:`~.sets.paper_set`), or ``"even"``, ``num_models`` evenly spaced
    values over the paper's range (:func:`~.sets.even_set`); both with the nominal first.
    """
    if kind not in KINDS:
        raise ValueError(f"the kind of a default set must be one of {list(KINDS)}, got {kind!r}")
    given = {}
    for spec in specs:
        task, made = set_from_spec(spec)
        given[task] = held_points(made, box_samples, seed) if isinstance(made, Box) else made

    def default(task: str) -> UncertaintySet:
        return even_set(task, num_models) if kind == "even" else paper_set(task, seed, num_models)

    return tuple(given[t] if t in given else default(t) for t in tasks)
