"""The set of CartPole models a linear agent's robust backup takes its minimum over.

The linear agents learn CartPole alone (their features are CartPole's), so their config
names one set, with the deep agents' flags and the same spec grammar
(:data:`robust_options.envs.specs.GRAMMAR`): ``uncertainty`` (a grid or a saved finite
set; empty: by ``uncertainty_kind``), ``num_models`` and ``uncertainty_seed``. The
defaults are the paper's five sampled lengths with seed 0 plus the nominal model.

The robust backup is a minimum over the set's models
(:func:`robust_options.robust.robust_target`), so a box, a continuous set, is refused:
its minimum would need a search over the box through a piecewise-constant critic. A
non-robust agent (``robust=False``: misspecified, ASAP, the nominal ROPI baseline) never
reads the set, so it refuses a set given to it rather than save one it did not use.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from robust_options.config import field, is_int, require
from robust_options.envs import specs
from robust_options.envs.sets import UncertaintySet

TASK = "CartPole"
FIELDS = ("uncertainty", "uncertainty_kind", "num_models", "uncertainty_seed")


@dataclasses.dataclass(frozen=True)
class SetFields:
    """The config fields that make a linear agent's set (:func:`model_set`)."""

    uncertainty: tuple[str, ...] = field(
        (),
        f"{TASK}'s own set, replacing the uncertainty_kind set: a grid or a saved finite set "
        f"of the grammar (a box is refused: the linear robust backup takes the minimum over "
        f"finite models): " + specs.GRAMMAR,
    )
    uncertainty_kind: Literal["sampled", "even"] = field(
        "sampled",
        "'sampled': num_models draws from the paper's distribution of pole lengths; 'even': "
        "num_models evenly spaced lengths over the paper's range (both with the nominal "
        "model first)",
    )
    num_models: int = field(5, "models of the uncertainty_kind set (the paper: 5), plus nominal")
    uncertainty_seed: int = field(0, "seed of the sampled set")


def check_set_fields(config: SetFields, robust: bool) -> None:
    """Validates ``config``'s set fields; every error names the field and its value.

    The spec must already be inline (``Task=FILE.json`` read by
    :func:`robust_options.config.prepare_overrides`, so that constructing a config reads
    no file), build a finite set of :data:`TASK` models, and be given to a robust agent.
    """
    given = config.uncertainty
    ok = isinstance(given, tuple) and all(isinstance(s, str) for s in given)
    require(ok, "uncertainty", given, "a tuple of set specs (strings)")
    require(len(given) <= 1, "uncertainty", given, f"at most one spec, a set of {TASK} models")
    kind = config.uncertainty_kind
    require(kind in specs.KINDS, "uncertainty_kind", kind, f"one of {list(specs.KINDS)}")
    num_models = config.num_models
    require(is_int(num_models) and num_models >= 1, "num_models", num_models, "an integer >= 1")
    seed = config.uncertainty_seed
    require(is_int(seed) and seed >= 0, "uncertainty_seed", seed, "an integer >= 0")
    if not robust:
        defaults = {f.name: f.default for f in dataclasses.fields(SetFields)}
        changed = {n: getattr(config, n) for n in FIELDS if getattr(config, n) != defaults[n]}
        require(
            not changed,
            next(iter(changed), "uncertainty"),
            next(iter(changed.values()), None),
            "left at its default: a non-robust linear agent learns from the nominal model "
            "alone and never reads the set (robust-asap and ropi take one)",
        )
    for spec in given:
        _check_spec(spec)


def _check_spec(spec: str) -> None:
    """One ``uncertainty`` spec: inline, a valid finite set of :data:`TASK` models."""
    task, _, is_box = specs.config_spec(spec)
    require(task == TASK, "uncertainty", spec, f"a set of {TASK} models (the linear agents' task)")
    require(
        not is_box,
        "uncertainty",
        spec,
        "a finite set, a grid 'lo:hi:n' or 'v1/v2/...' (a box 'lo~hi', or a box-trained "
        "run's saved points, is continuous: the linear robust backup takes its minimum over "
        "finite models)",
    )


def model_set(config: SetFields) -> UncertaintySet:
    """The set of :data:`TASK` models ``config`` names: its spec's, else by its kind."""
    return specs.sets_for(
        (TASK,),
        config.uncertainty,
        config.uncertainty_kind,
        config.num_models,
        config.uncertainty_seed,
        box_samples=0,  # no box reaches here (check_set_fields)
    )[0]
