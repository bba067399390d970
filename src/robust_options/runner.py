"""The training driver shared by every algorithm: run directory, chunks, checkpoints, resume.

An :class:`~robust_options.algorithm.Algorithm` supplies ``init(key, hyperparams) ->
state`` and ``run_chunk(state) -> (state, metrics)``, pure and jittable. :func:`run` vmaps both over
seeds, jits them once, and runs ``num_chunks`` chunks; after each chunk it appends the
metrics to ``metrics.csv``, checks the loss is finite, saves an orbax checkpoint and
prints progress. ``resume=True`` restores the latest checkpoint and runs the remaining
chunks, so a killed run ends with the same state as an uninterrupted one.

Run directory::

    DIR/config.json        everything needed to rerun (algorithm, config, seeds, versions)
    DIR/uncertainty/*.json the exact uncertainty sets (``UncertaintySet.save``)
    DIR/plugins/*.py       copies of the plugin files (``algorithms.write_plugin_copies``)
    DIR/metrics.csv        one row per (chunk, seed)
    DIR/curves.png         learning curves, mean and range over seeds
    DIR/checkpoints/       orbax checkpoints, the latest two chunks
"""

from __future__ import annotations

import csv
import json
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TextIO

import jax
import numpy as np

from robust_options.algorithm import REQUIRED_METRICS, Algorithm
from robust_options.checkpoint import Checkpoints
from robust_options.devices import SeedSplit
from robust_options.staged import refuse_existing, staged_output

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.csv"
CURVES_FILE = "curves.png"
# The layout of run directories (config.json and the checkpointed state). A directory of
# another layout is refused naming the layout, so that its user knows what can read it.
FORMAT_VERSION = 4
_WRITTEN_BY = {
    1: "robust-options 0.1: no 'format' key, the deep state's older field names",
    2: "robust-options 0.1: no per-model returns in the deep state",
    3: "robust-options 0.1: hyperparameters as a dict or step sizes in the state",
}


def check_format(record: Mapping[str, Any], run_dir: str | os.PathLike) -> None:
    """Refuses a run directory written in another format, naming both versions."""
    found = record.get("format", 1)
    if found != FORMAT_VERSION:
        writer = _WRITTEN_BY.get(found, "a newer robust-options")
        raise ValueError(
            f"{run_dir} was written in run-directory format {found} ({writer}); this version "
            f"reads format {FORMAT_VERSION}: retrain it, or read it with the version that "
            "wrote it"
        )


class NonFiniteLossError(RuntimeError):
    """A seed's loss became NaN or infinite; the last good checkpoint is kept."""


def _jsonable(record: Mapping[str, Any]) -> Any:
    return json.loads(json.dumps(record, default=str))


def check_directory(
    out: str | os.PathLike, record: Mapping[str, Any], *, resume: bool, overwrite: bool
) -> None:
    """Raises what :func:`prepare_directory` would refuse, writing nothing: a resume of a
    directory that is not a run (``FileNotFoundError``), of another format or config
    (``ValueError``, naming the differences), or a fresh run into a directory that holds
    output without ``overwrite`` (``FileExistsError``)."""
    out = os.fspath(out)
    config_path = os.path.join(out, CONFIG_FILE)
    if not resume:
        refuse_existing(out, overwrite=overwrite, refusal=_refusal(out))
        return
    if not os.path.exists(config_path):
        raise FileNotFoundError(f"cannot resume {out}: {config_path} does not exist")
    with open(config_path) as f:
        saved = json.load(f)
    check_format(saved, out)
    diffs = _differences(saved, {"format": FORMAT_VERSION, **_jsonable(record)})
    if diffs:
        raise ValueError(
            f"cannot resume {out}: its config differs from the one given: {'; '.join(diffs)}"
        )


def _refusal(out: str) -> str:
    return (
        f"{out} already holds a run; pass --resume to continue it, "
        "--overwrite to replace it, or choose another --out"
    )


def prepare_directory(
    out: str | os.PathLike,
    record: Mapping[str, Any],
    *,
    resume: bool,
    overwrite: bool,
    write_files: Callable[[str], None] | None = None,
) -> None:
    """Creates a fresh run directory, or checks that ``out`` is the same run to resume.

    Never replaces an existing run unless ``overwrite`` is set; a resume whose
    ``record`` (config) differs from the saved one is refused, naming the differences
    (:func:`check_directory`). A fresh directory's ``config.json`` and ``write_files``'
    files are staged (:func:`~robust_options.staged.staged_output`): should writing them
    fail, ``out`` keeps what it held.
    """
    out = os.fspath(out)
    check_directory(out, record, resume=resume, overwrite=overwrite)
    if resume:
        return
    with staged_output(out, overwrite=overwrite, refusal=_refusal(out), prefix=".run-") as staging:
        with open(os.path.join(staging, CONFIG_FILE), "x") as f:
            json.dump({"format": FORMAT_VERSION, **_jsonable(record)}, f, indent=2)
        if write_files is not None:
            write_files(staging)


def _differences(saved: Any, wanted: Any, path: str = "") -> list[str]:
    if isinstance(saved, dict) and isinstance(wanted, dict):
        out = []
        for key in sorted(set(saved) | set(wanted)):
            if key == "versions":
                continue  # a resume on upgraded packages is allowed (and recorded anew)
            out += _differences(saved.get(key), wanted.get(key), f"{path}{key}.")
        return out
    return [] if saved == wanted else [f"{path.rstrip('.')}: saved {saved!r}, given {wanted!r}"]


def _read_rows(path: str, max_chunk: int) -> list[dict[str, str]]:
    if not os.path.exists(path):
        return []
    with open(path, newline="") as f:
        return [row for row in csv.DictReader(f) if int(row["chunk"]) <= max_chunk]


def _write_rows(path: str, rows: list[dict[str, Any]]) -> None:
    """Rewrites ``path`` atomically (a kill mid-write leaves the old file)."""
    if not rows:
        return
    tmp = path + ".tmp"
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    os.replace(tmp, path)


def _columns(metrics: Mapping[str, np.ndarray], labels: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Per-seed columns: scalars as they are, vectors as one column per label."""
    out = {}
    for name, values in metrics.items():
        if values.ndim == 1:
            out[name] = values
            continue
        flat = values.reshape(len(values), -1)
        names = labels if flat.shape[1] == len(labels) else range(flat.shape[1])
        for i, label in enumerate(names):
            out[f"{name}/{label}"] = flat[:, i]
    return out


def _rows_of(chunk: int, columns: Mapping[str, np.ndarray]) -> list[dict[str, Any]]:
    num_seeds = len(next(iter(columns.values())))
    return [
        {"chunk": chunk, "seed": seed, **{k: float(v[seed]) for k, v in columns.items()}}
        for seed in range(num_seeds)
    ]


def _check_metrics(chunk: int, metrics: Mapping[str, np.ndarray], seeds: np.ndarray) -> None:
    """Every required metric is there, and every seed's loss stayed finite."""
    missing = [name for name in REQUIRED_METRICS if name not in metrics]
    if missing:
        raise ValueError(f"run_chunk's metrics lack {missing} (algorithm.REQUIRED_METRICS)")
    bad = np.flatnonzero(metrics["nonfinite_loss"])
    if bad.size:
        steps = metrics.get("env_steps")
        where = "" if steps is None else f" (env steps {np.asarray(steps[bad[0]]).tolist()})"
        raise NonFiniteLossError(
            f"the loss is not finite for seed(s) {seeds[bad].tolist()} in chunk {chunk}{where}; "
            f"stopped, keeping the checkpoint of chunk {chunk - 1}"
        )


def _progress(chunk: int, total: int, columns: Mapping[str, np.ndarray], rate: float | None) -> str:
    parts = [f"[chunk {chunk}/{total}]"]
    for name, values in columns.items():
        if name.startswith(("env_steps", "episodes", "chunk_episodes")):
            parts.append(f"{name} {int(values.mean()):,}")
        else:  # in float64: a float32 spread of large finite values overflows to inf
            wide = np.asarray(values, np.float64)
            parts.append(f"{name} {wide.mean():.4g}±{wide.std():.2g}")
    if rate is not None:
        parts.append(f"{rate:,.0f} env steps/s")
    return " | ".join(parts)


HIDDEN_BY_DEFAULT = frozenset({"nonfinite_loss", "first_nonfinite_step", "done"})


def _shown(column: str, progress: tuple[str, ...] | None) -> bool:
    name = column.split("/")[0]
    return name not in HIDDEN_BY_DEFAULT if progress is None else name in progress


def _steps_per_second(
    metrics: Mapping[str, np.ndarray], previous: list[dict[str, Any]], seconds: float
) -> float | None:
    """Env steps taken in the chunk by all seeds (and tasks) together, per second."""
    if "env_steps" not in metrics:
        return None
    now = float(np.sum(metrics["env_steps"]))
    before = sum(float(v) for r in previous for k, v in r.items() if k.startswith("env_steps"))
    return (now - before) / seconds


def run(
    algorithm: Algorithm,
    out: str | os.PathLike,
    *,
    seed: int,
    num_seeds: int,
    record: Mapping[str, Any],
    resume: bool = False,
    overwrite: bool = False,
    write_files: Callable[[str], None] | None = None,
    log: TextIO | None = None,
    devices: Sequence[jax.Device] | None = None,
) -> Any:
    """Trains ``num_seeds`` seeds (vmapped) in chunks; returns the final batched state.

    Seed ``i`` (the ``seed`` column of ``metrics.csv``) starts from key ``i`` of
    ``jax.random.split(jax.random.key(seed), num_seeds)``. The seeds are split over
    ``devices`` (default: every device of jax's default backend), a group
    of them per device, trained side by side; each seed's numbers are those of one batch.
    """
    out, log = os.fspath(out), log or sys.stdout
    prepare_directory(out, record, resume=resume, overwrite=overwrite, write_files=write_files)
    for note in algorithm.notes:
        print(note, file=log, flush=True)
    init = jax.jit(jax.vmap(algorithm.start))
    run_chunk = jax.jit(jax.vmap(algorithm.run_chunk))
    seeds = np.arange(num_seeds)
    split = SeedSplit.over(num_seeds, devices or jax.devices())
    keys = split.split(jax.random.split(jax.random.key(seed), num_seeds))
    parts = [init(k) for k in keys]
    checkpoints = Checkpoints(os.path.join(out, "checkpoints"))
    start = (checkpoints.latest() or 0) if resume else 0
    if start:
        parts = split.split(checkpoints.restore(start, split.gather(parts)))
        print(f"resumed {out} after chunk {start}/{algorithm.num_chunks}", file=log, flush=True)
    state = split.gather(parts)
    metrics_path = os.path.join(out, METRICS_FILE)
    rows = _read_rows(metrics_path, start)
    try:
        for chunk in range(start + 1, algorithm.num_chunks + 1):
            tic = time.perf_counter()
            parts, metrics = zip(*[run_chunk(part) for part in parts], strict=True)  # all at once
            per_group = jax.device_get(list(metrics))  # each a leading seed axis
            metrics = {k: np.concatenate([m[k] for m in per_group]) for k in per_group[0]}
            state = split.gather(parts)
            _check_metrics(chunk, metrics, seeds)
            columns = _columns(metrics, algorithm.tasks)
            previous = rows[-num_seeds:] if rows else []
            rows += _rows_of(chunk, columns)
            _write_rows(metrics_path, rows)
            checkpoints.save(chunk, state)
            shown = {k: v for k, v in columns.items() if _shown(k, algorithm.progress)}
            rate = _steps_per_second(metrics, previous, time.perf_counter() - tic)
            print(_progress(chunk, algorithm.num_chunks, shown, rate), file=log, flush=True)
            if "done" in metrics and np.all(metrics["done"]):
                print(f"every seed has spent its budget after chunk {chunk}", file=log)
                break
    finally:
        checkpoints.close()
    from robust_options.plots import learning_curves  # matplotlib only when a run ends

    learning_curves(metrics_path, os.path.join(out, CURVES_FILE), algo=str(record["algo"]))
    return state
