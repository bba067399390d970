"""The registry of algorithms that ``train.py``, ``eval_sweep.py`` and the scripts share.

Each family (:mod:`robust_options.deep`; :mod:`robust_options.linear`: the actor-critic
agents and batch ROPI) supplies a :class:`~robust_options.trainer.Family`: its config
dataclass and a ``build`` that returns a :class:`~robust_options.trainer.Built`.
:func:`restore` rebuilds a saved run from its ``config.json`` and its latest checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any

import jax

from robust_options import runner
from robust_options.checkpoint import Checkpoints
from robust_options.config import prepare_overrides
from robust_options.deep.family import FAMILY as DEEP
from robust_options.linear.family import ACTOR_CRITIC, ROPI
from robust_options.trainer import Built, Family

FAMILIES: dict[str, Family] = {"deep": DEEP, "linear": ACTOR_CRITIC, "ropi": ROPI}
ALGO_FAMILY: dict[str, Family] = {a: f for f in FAMILIES.values() for a in f.algos}


def config_fields(algo: str) -> set[str]:
    """Fields a user may set for ``algo`` (those its name fixes excluded)."""
    family = ALGO_FAMILY[algo]
    return {f.name for f in dataclasses.fields(family.config_cls)} - set(family.fixed)


def build(algo: str, overrides: dict[str, Any]) -> Built:
    """The algorithm named ``algo`` with config ``overrides``; unknown names raise.

    The overrides are prepared first (:func:`robust_options.config.prepare_overrides`:
    plugins imported, ``Task=FILE.json`` sets read into the specs), as a config's own
    construction does neither.
    """
    if algo not in ALGO_FAMILY:
        raise ValueError(f"unknown algorithm {algo!r}; choose one of {sorted(ALGO_FAMILY)}")
    return ALGO_FAMILY[algo].build(algo, prepare_overrides(overrides))


def read_record(run_dir: str | os.PathLike) -> dict[str, Any]:
    """A run directory's ``config.json``, refused when a format this version cannot read
    (:data:`~robust_options.runner.READABLE_FORMATS`) wrote it."""
    path = os.path.join(run_dir, runner.CONFIG_FILE)
    if not os.path.exists(path):
        raise FileNotFoundError(f"{run_dir} is not a run directory: {path} does not exist")
    with open(path) as f:
        record = json.load(f)
    runner.check_format(record, run_dir, runner.READABLE_FORMATS)
    return record


def restore(run_dir: str | os.PathLike) -> tuple[Built, Any, dict[str, Any]]:
    """A saved run: ``(built, state of every seed at its latest checkpoint, record)``.

    A run of an older readable format is read into the current state structure: a leaf
    added since takes its value in a fresh ``init`` of the run's seeds.
    """
    record = read_record(run_dir)
    built = build(record["algo"], from_json(record["algo"], record["config"]))
    keys = jax.random.split(jax.random.key(record["seed"]), record["seeds"])
    older = record.get("format", 1) != runner.FORMAT_VERSION
    init = jax.vmap(built.trainer.init)
    like = init(keys) if older else jax.eval_shape(init, keys)
    checkpoints = Checkpoints(os.path.join(run_dir, "checkpoints"))
    try:
        latest = checkpoints.latest()
        if latest is None:
            raise FileNotFoundError(f"{run_dir} has no checkpoint yet")
        state = (
            checkpoints.restore_into(latest, like) if older else checkpoints.restore(latest, like)
        )
    finally:
        checkpoints.close()
    return built, state, record


def from_json(algo: str, saved: dict[str, Any]) -> dict[str, Any]:
    """Config values as the dataclass wants them (JSON turned tuples into lists)."""
    allowed = config_fields(algo)
    return {k: tuple(v) if isinstance(v, list) else v for k, v in saved.items() if k in allowed}
