"""The search driver: candidates in chunks of one compiled call, resume, outputs."""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import numpy as np

from robust_options import algorithms, runner
from robust_options.search.members import AXIS, Evaluation, member_fn, run_members, vectorised
from robust_options.search.ranking import markdown, return_range, summarise, train_args
from robust_options.search.space import Dimension, candidates, configs_of

RESULTS_CSV, RESULTS_MD = "results.csv", "results.md"
BEST_JSON, BEST_ARGS = "best_config.json", "best_config.args"


@dataclasses.dataclass(frozen=True)
class Search:
    """What a search is: everything that decides its results (saved in config.json).

    Attributes:
      algo: the algorithm searched (any registered ``--algo``).
      base: its config every candidate starts from (static fields shared); candidate 0.
      space: the searched fields.
      method: ``"grid"`` or ``"random"``.
      num_configs: random draws (``random`` only).
      search_seed: seed of the draws.
      seeds: training seeds per config; seed ``j`` is key ``j`` of
        ``jax.random.split(jax.random.key(seed), seeds)``, as in ``train.py``.
      seed: the base training seed.
      evaluation: the objective's grids and episodes.
    """

    algo: str
    base: Any
    space: Mapping[str, Dimension]
    method: str
    num_configs: int
    search_seed: int
    seeds: int
    seed: int
    evaluation: Evaluation

    def candidates(self) -> list[dict[str, Any]]:
        """The configs this search evaluates (:func:`candidates` of its space)."""
        return candidates(self.space, self.method, self.num_configs, self.search_seed, self.base)

    def record(self, values: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
        """The JSON-ready description of this search over the configs ``values``."""
        e = self.evaluation
        return {
            "algo": self.algo,
            "base": dataclasses.asdict(self.base),
            "space": {n: d.spec() for n, d in self.space.items()},
            "method": self.method,
            "num_configs": self.num_configs,
            "search_seed": self.search_seed,
            "seeds": self.seeds,
            "seed": self.seed,
            "grids": {
                t: {f: [float(x) for x in v] for f, v in g.items()} for t, g in e.grids.items()
            },
            "episodes": e.episodes,
            "eval_seed": e.seed,
            "candidates": [dict(v) for v in values],
        }


def _chunk_path(out: str, first: int) -> str:
    return os.path.join(out, "chunks", f"configs_{first:05d}.npz")


def load_chunks(out: str) -> dict[int, dict[str, np.ndarray]]:
    """Finished configs of a search directory: config -> its results (seeds leading)."""
    folder = os.path.join(out, "chunks")
    done: dict[int, dict[str, np.ndarray]] = {}
    for name in sorted(os.listdir(folder)) if os.path.isdir(folder) else []:
        if not name.endswith(".npz"):
            continue
        with np.load(os.path.join(folder, name)) as chunk:
            for j, config in enumerate(chunk["config_ids"]):
                done[int(config)] = {k: chunk[k][j] for k in chunk.files if k != "config_ids"}
    return done


def save_chunk(out: str, ids: Sequence[int], result: Mapping[str, np.ndarray]) -> None:
    """One finished chunk, atomically (a kill mid-write leaves no partial chunk)."""
    path = _chunk_path(out, ids[0])
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = path[: -len(".npz")] + ".tmp.npz"
    np.savez(tmp, config_ids=np.asarray(ids), **result)
    os.replace(tmp, path)


def run_search(
    search: Search,
    out: str | os.PathLike,
    *,
    max_configs_per_call: int,
    resume: bool = False,
    overwrite: bool = False,
    devices: Sequence[jax.Device] | None = None,
    log: Callable[[str], None] = print,
) -> list[dict[str, Any]]:
    """Runs (or resumes) a search into ``out``; returns the ranked rows.

    Every config is checked and the function built before anything is written. Configs
    run ``max_configs_per_call`` at a time (x seeds, padded so every call has the same
    shape and compiles once); each finished chunk is saved, and a resumed search runs
    only the configs no saved chunk holds. Only process 0 writes (multi-host).
    """

    out = os.fspath(out)
    values = search.candidates()
    configs = configs_of(search.base, values)
    agent = algorithms.family_of(search.algo).make_train(search.base, AXIS)
    member = member_fn(agent, search.evaluation)
    writer = jax.process_index() == 0
    if writer:
        runner.prepare_directory(out, search.record(values), resume=resume, overwrite=overwrite)
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices("hparam_search: directory ready")
    done = load_chunks(out)
    todo = [i for i in range(len(configs)) if i not in done]
    per_call = min(max_configs_per_call, max(1, len(todo)))
    num_calls = -(-len(todo) // per_call)
    log(
        f"{len(configs)} configs x {search.seeds} seeds; {len(done)} configs done before, "
        f"{len(todo)} to run in {num_calls} call(s) of {per_call} configs"
        + (f" on {len(devices)} devices" if devices and len(devices) > 1 else "")
    )
    keys = np.asarray(
        jax.random.key_data(jax.random.split(jax.random.key(search.seed), search.seeds))
    )
    hps = agent.stack(configs)
    compiled = vectorised(member)
    tic = time.perf_counter()
    for call, start in enumerate(range(0, len(todo), per_call), 1):
        ids = todo[start : start + per_call]
        idx = np.repeat([ids[min(j, len(ids) - 1)] for j in range(per_call)], search.seeds)
        member_hps = jax.tree.map(lambda x, idx=idx: np.asarray(x)[idx], hps)
        member_keys = np.tile(keys, (per_call, 1))
        result = run_members(member, member_keys, member_hps, devices, compiled)
        result = {
            k: v.reshape(per_call, search.seeds, *v.shape[1:])[: len(ids)]
            for k, v in result.items()
        }
        if writer:
            save_chunk(out, ids, result)
        done.update({i: {k: v[j] for k, v in result.items()} for j, i in enumerate(ids)})
        log(
            f"[call {call}/{num_calls}] configs {ids[0]}-{ids[-1]} done; {len(done)}/"
            f"{len(configs)} configs, {time.perf_counter() - tic:.0f} s"
        )
    results = {k: np.stack([done[i][k] for i in range(len(configs))]) for k in done[0]}
    spans = {
        t: return_range(t, int(agent.sets[t].nominal.max_steps_in_episode)) for t in agent.tasks
    }
    rows = summarise(values, results, spans)
    if writer:
        write_outputs(out, rows, configs, list(search.space), agent.tasks, search.algo)
    return rows


def write_outputs(
    out: str,
    rows: Sequence[Mapping[str, Any]],
    configs: Sequence[Any],
    fields: Sequence[str],
    tasks: Sequence[str],
    algo: str,
) -> None:
    """``results.csv`` / ``results.md`` (ranked) and the best config as JSON and flags."""
    with open(os.path.join(out, RESULTS_CSV), "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    with open(os.path.join(out, RESULTS_MD), "w") as f:
        f.write(markdown(rows, fields, tasks))
    best = configs[rows[0]["config"]]
    with open(os.path.join(out, BEST_JSON), "w") as f:
        json.dump(dataclasses.asdict(best), f, indent=2)
    with open(os.path.join(out, BEST_ARGS), "w") as f:
        f.write(" ".join(train_args(best, algo)) + "\n")
