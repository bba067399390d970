"""The registry of algorithms that ``train.py``, ``eval_sweep.py``, the audit and the search
share, and the restore of a saved run.

Each family (:mod:`robust_options.qlearning`: the Q-learners; :mod:`robust_options.actor_critic`;
:mod:`robust_options.linear`: the online linear agents and batch ROPI) is a
:class:`~robust_options.algorithm.Family`, registered here; :func:`register` adds one
from elsewhere (a plugin, a test). :func:`make_train` builds any ``--algo`` from config
overrides into an :class:`~robust_options.algorithm.Algorithm`; :func:`restore` rebuilds a
saved run from its ``config.json`` and its latest checkpoint.

A run whose plugins include files saves, for each, its path and the sha256 of the code it
trained with (``config.json``'s ``plugin_files``) and a copy (``plugins/``), which a later
restore imports where the path is gone (:func:`import_run_plugins`).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sys
from collections.abc import Callable, Sequence
from typing import Any

import jax

from robust_options import config as cfg
from robust_options import runner
from robust_options.actor_critic.family import FAMILY as ACTOR_CRITIC
from robust_options.algorithm import Algorithm, Family
from robust_options.checkpoint import Checkpoints
from robust_options.linear.family import LINEAR, ROPI
from robust_options.qlearning.family import FAMILY as Q_LEARNING

FAMILIES: dict[str, Family] = {}


def register(family: Family) -> Family:
    """Adds ``family`` to the registry; a family name or an ``--algo`` name taken already
    is refused, naming it."""
    if family.name in FAMILIES and FAMILIES[family.name] is not family:
        raise ValueError(f"a family named {family.name!r} is registered already")
    elsewhere = {a for name, f in FAMILIES.items() if name != family.name for a in f.algos}
    taken = sorted(set(family.algos) & elsewhere)
    if taken:
        raise ValueError(f"family {family.name!r}: the algorithms {taken} are registered already")
    FAMILIES[family.name] = family
    return family


for _family in (Q_LEARNING, LINEAR, ROPI, ACTOR_CRITIC):
    register(_family)


def algos() -> list[str]:
    """Every registered ``--algo`` name, sorted."""
    return sorted(a for f in FAMILIES.values() for a in f.algos)


def family_of(algo: str) -> Family:
    """The family that builds ``algo``; an unknown name raises, listing the known ones."""
    for family in FAMILIES.values():
        if algo in family.algos:
            return family
    raise ValueError(f"unknown algorithm {algo!r}; choose one of {algos()}")


def config_fields(algo: str) -> set[str]:
    """Fields a user may set for ``algo`` (those its name fixes excluded)."""
    family = family_of(algo)
    return {f.name for f in dataclasses.fields(family.config_cls)} - set(family.fixed)


def configure(algo: str, overrides: dict[str, Any]) -> Any:
    """The validated config of ``algo`` under ``overrides``, prepared first
    (:func:`robust_options.config.prepare_overrides`: plugins imported, ``Task=FILE.json``
    sets read into the specs), as a config's own construction does neither."""
    return family_of(algo).configure(algo, cfg.prepare_overrides(overrides))


def make_train(algo: str, overrides: dict[str, Any], axis_name: str | None = None) -> Algorithm:
    """The algorithm named ``algo`` with config ``overrides`` (:func:`configure`);
    ``axis_name``: the ``vmap`` axis over a search's runs, if any."""
    return family_of(algo).make_train(configure(algo, overrides), axis_name)


def read_record(run_dir: str | os.PathLike) -> dict[str, Any]:
    """A run directory's ``config.json``, refused when another format wrote it."""
    path = os.path.join(run_dir, runner.CONFIG_FILE)
    if not os.path.exists(path):
        raise FileNotFoundError(f"{run_dir} is not a run directory: {path} does not exist")
    with open(path) as f:
        record = json.load(f)
    runner.check_format(record, run_dir)
    return record


def restore(run_dir: str | os.PathLike) -> tuple[Algorithm, Any, dict[str, Any]]:
    """A saved run: ``(algorithm, state of every seed at its latest checkpoint, record)``."""
    record = read_record(run_dir)
    import_run_plugins(record, run_dir)
    algorithm = make_train(record["algo"], from_json(record["algo"], record["config"]))
    keys = jax.random.split(jax.random.key(record["seed"]), record["seeds"])
    like = jax.eval_shape(jax.vmap(algorithm.start), keys)
    checkpoints = Checkpoints(os.path.join(run_dir, "checkpoints"))
    try:
        latest = checkpoints.latest()
        if latest is None:
            raise FileNotFoundError(f"{run_dir} has no checkpoint yet")
        state = checkpoints.restore(latest, like)
    finally:
        checkpoints.close()
    return algorithm, state, record


def from_json(algo: str, saved: dict[str, Any]) -> dict[str, Any]:
    """Config values as the dataclass wants them (JSON turned tuples into lists)."""
    allowed = config_fields(algo)
    return {k: tuple(v) if isinstance(v, list) else v for k, v in saved.items() if k in allowed}


PLUGIN_COPIES = "plugins"  # a run's copies of its plugin files


def plugin_files(plugins: Sequence[str]) -> list[dict[str, str]]:
    """The ``plugin_files`` record of a run's plugins (imported already): for each file,
    its path, the sha256 of the code imported and its copy's place in the run (files of
    one name are one module, :func:`~robust_options.config.plugin_module_name`)."""
    return [
        {
            "plugin": path,
            "sha256": cfg.code_sha256(sys.modules[cfg.plugin_module_name(path)]),
            "copy": f"{PLUGIN_COPIES}/{cfg.plugin_module_name(path)}.py",
        }
        for path in plugins
        if cfg.is_plugin_file(path)
    ]


def write_plugin_copies(directory: str, files: Sequence[dict[str, str]]) -> None:
    """Copies each plugin file's imported code into ``directory`` (a run), where ``files``
    (:func:`plugin_files`) say; a file changed since its import is refused."""
    for entry in files:
        source = sys.modules[cfg.plugin_module_name(entry["plugin"])].__file__
        copy = os.path.join(directory, entry["copy"])
        os.makedirs(os.path.dirname(copy), exist_ok=True)
        shutil.copyfile(source, copy)
        if cfg.file_sha256(copy) != entry["sha256"]:
            raise ValueError(f"plugins: {source} changed while the run was being set up")


def import_run_plugins(
    record: dict[str, Any], run_dir: str | os.PathLike, log: Callable[[str], None] = print
) -> None:
    """Imports the plugin files a run saved (``record["plugin_files"]``), each from
    :func:`plugin_source`; code that differs from what the run trained with is imported
    with a warning."""
    for entry in record.get("plugin_files", []):
        path, saved = entry["plugin"], entry["sha256"]
        imported = cfg.code_sha256(cfg.import_plugin_file(path, plugin_source(entry, run_dir, log)))
        if imported != saved:
            log(
                f"warning: {run_dir} trained with {path} at sha256 {saved}; the code "
                f"imported has sha256 {imported}"
            )


def plugin_source(
    entry: dict[str, str], run_dir: str | os.PathLike, log: Callable[[str], None]
) -> str:
    """The file to import a run's plugin from: its path; where that is gone, the same code
    imported already (``eval_sweep.py --plugins FILE``), else the run's copy, which ``log``
    names with its hash (importing it runs its code), refused unless the hash is the
    saved one."""
    path, saved = entry["plugin"], entry["sha256"]
    if os.path.isfile(path):
        return path
    loaded = sys.modules.get(cfg.plugin_module_name(path))
    elsewhere = getattr(loaded, "__file__", None) or ""
    if loaded is not None and os.path.isfile(elsewhere) and cfg.code_sha256(loaded) == saved:
        return elsewhere
    copy = os.path.join(os.fspath(run_dir), entry["copy"])
    found = cfg.file_sha256(copy) if os.path.isfile(copy) else None
    if found != saved:
        state = "is missing" if found is None else f"has changed (sha256 {found}, saved {saved})"
        raise ValueError(
            f"{run_dir}'s plugin {path} is gone, and its copy {copy} {state}: refused, as "
            "importing it runs its code"
        )
    log(f"{path} is gone: importing the run's copy {copy} (sha256 {saved}), which runs its code")
    return copy
