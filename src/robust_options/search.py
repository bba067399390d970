"""Vectorised hyperparameter search for the deep agents, ranked by a robust objective.

A *space* maps traced fields of :class:`robust_options.dqn.DQNConfig` (``dqn.TRACED``) to
values: an explicit list, or a log / linear range, continuous or with a point count.
The candidates (a grid, or random draws, plus the base config) differ only in traced
fields, so they share one compiled function: :func:`member_fn` trains one config x seed
(``DQN.train`` with its :class:`~robust_options.dqn.Hyperparams`) and evaluates the greedy
policy of every task on its nominal model and on an evaluation grid of models
(``evaluate_grid``, common random numbers for every member). ``vmap`` over members, then
``jit``; with several devices the member axis is sharded over a 1-D mesh
(:func:`shard`), so one call spreads over every device of every host.

The objective of a config is robust rather than nominal: per task, the mean return over
the grid (and its worst setting), scaled to [0, 1] by the task's return range, then
averaged over tasks (:func:`summarise`).
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import json
import math
import os
import time
import typing
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import tomllib
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from robust_options import dqn, runner, sweep
from robust_options.envs import uncertainty
from robust_options.evaluate import evaluate_grid

AXIS = "members"  # the config x seed axis: the vmap axis name and the mesh axis
REWARD_PER_STEP = {"CartPole": 1.0, "Acrobot": -1.0}  # returns span [0, T] or [-T, 0]


@dataclasses.dataclass(frozen=True)
class Dimension:
    """One searched field.

    Attributes:
      name: a traced field of ``DQNConfig``.
      kind: ``"values"`` (an explicit list), ``"log"`` or ``"linear"`` (a range).
      values: the list (``"values"``).
      low, high: the range's bounds (``low < high``; both > 0 for ``"log"``).
      num: points of a range on a grid (``None``: continuous; random search only).
    """

    name: str
    kind: str
    values: tuple[float, ...] = ()
    low: float = math.nan
    high: float = math.nan
    num: int | None = None

    def points(self) -> tuple[float, ...] | None:
        """The finite set of values, or ``None`` for a continuous range."""
        if self.kind == "values":
            return self.values
        if self.num is None:
            return None
        if self.kind == "log":
            return tuple(np.geomspace(self.low, self.high, self.num).tolist())
        return tuple(np.linspace(self.low, self.high, self.num).tolist())

    def draw(self, rng: np.random.Generator) -> float:
        """One value at random: uniform over the points, or (log-)uniform over the range."""
        points = self.points()
        if points is not None:
            return points[rng.integers(len(points))]
        if self.kind == "log":
            return float(np.exp(rng.uniform(np.log(self.low), np.log(self.high))))
        return float(rng.uniform(self.low, self.high))

    def spec(self) -> str:
        """The dimension as ``parse_dimension`` reads it."""
        if self.kind == "values":
            return ",".join(repr(v) for v in self.values)
        tail = "" if self.num is None else f":{self.num}"
        return f"{self.kind}:{self.low!r}:{self.high!r}{tail}"


def _bad(name: str, text: Any, requirement: str) -> ValueError:
    return ValueError(f"search space {name}={text}: {requirement}")


def _number(name: str, text: str, spec: Any) -> float:
    try:
        value = float(text)
    except ValueError:
        raise _bad(name, spec, f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise _bad(name, spec, f"{text!r} is not finite")
    return value


def check_field(name: str) -> None:
    """``name`` is a field of ``DQNConfig`` that can be traced, or a ValueError says why."""
    fields = {f.name for f in dataclasses.fields(dqn.DQNConfig)}
    if name not in fields:
        raise ValueError(
            f"search space: unknown field {name!r}; searchable fields: {', '.join(dqn.TRACED)}"
        )
    if name not in dqn.TRACED:
        raise ValueError(
            f"search space: {name!r} is static (it sets an array shape, a loop length or a "
            f"code path, so it cannot vary inside one compiled call); searchable fields: "
            f"{', '.join(dqn.TRACED)}"
        )


def parse_dimension(name: str, spec: str | Sequence[float]) -> Dimension:
    """``v1,v2,...`` | ``log:lo:hi[:n]`` | ``linear:lo:hi[:n]`` (or a list) -> a Dimension."""
    check_field(name)
    if not isinstance(spec, str):
        items = list(spec)
        if not items:
            raise _bad(name, items, "an empty list of values")
        return Dimension(name, "values", tuple(_number(name, str(v), items) for v in items))
    head, _, rest = spec.partition(":")
    if head not in ("log", "linear"):
        texts = [t.strip() for t in spec.split(",")]
        if not spec.strip() or any(not t for t in texts):
            raise _bad(name, repr(spec), "an empty value; give v1,v2,... or log:lo:hi[:n]")
        return Dimension(name, "values", tuple(_number(name, t, spec) for t in texts))
    parts = rest.split(":")
    if len(parts) not in (2, 3):
        raise _bad(name, spec, f"a range must look like {head}:low:high or {head}:low:high:n")
    low, high = (_number(name, t, spec) for t in parts[:2])
    if not low < high:
        raise _bad(name, spec, f"an empty range: low ({low!r}) must be < high ({high!r})")
    if head == "log" and low <= 0:
        raise _bad(name, spec, f"a log range needs bounds > 0, got low {low!r}")
    num = None
    if len(parts) == 3:
        if not parts[2].isdigit() or int(parts[2]) < 1:
            raise _bad(name, spec, f"the point count {parts[2]!r} must be an integer >= 1")
        num = int(parts[2])
    return Dimension(name, head, low=low, high=high, num=num)


def parse_space(items: Sequence[str]) -> dict[str, Dimension]:
    """``["learning_rate=log:1e-4:1e-3", "exploration_steps=5000,10000"]`` -> the space."""
    space: dict[str, Dimension] = {}
    for item in items:
        name, eq, spec = item.partition("=")
        if not eq or not name:
            raise ValueError(f"search space item {item!r} must look like field=spec")
        name = name.strip().replace("-", "_")
        if name in space:
            raise ValueError(f"search space: field {name!r} is given twice")
        space[name] = parse_dimension(name, spec)
    return space


def load_space(path: str | os.PathLike) -> dict[str, Dimension]:
    """A space file: a JSON or TOML table of ``field = "spec"`` or ``field = [values]``."""
    with open(path, "rb") as f:
        table = tomllib.load(f) if os.fspath(path).endswith(".toml") else json.load(f)
    if not isinstance(table, dict) or not table:
        raise ValueError(f"search space file {path} must hold a non-empty table of fields")
    return {name: parse_dimension(name, spec) for name, spec in table.items()}


def _as_field(name: str, value: float) -> Any:
    """``value`` in the type of ``DQNConfig.<name>`` (ranges of int fields are rounded)."""
    kind = typing.get_type_hints(dqn.DQNConfig)[name]
    return round(value) if kind is int else float(value)


def candidates(
    space: Mapping[str, Dimension],
    method: str,
    num_configs: int,
    seed: int,
    base: dqn.DQNConfig,
) -> list[dict[str, Any]]:
    """The searched values of every candidate, the base config's first, without repeats.

    ``grid``: the product of every dimension's points (ranges need a point count).
    ``random``: ``num_configs`` draws (a seeded numpy generator, so a resumed search
    draws the same candidates).
    """
    if method == "grid":
        axes = []
        for dim in space.values():
            points = dim.points()
            if points is None:
                raise _bad(dim.name, dim.spec(), "grid search needs a point count (…:low:high:n)")
            axes.append(points)
        draws = [dict(zip(space, p, strict=True)) for p in itertools.product(*axes)]
    elif method == "random":
        rng = np.random.default_rng(seed)
        draws = [{n: d.draw(rng) for n, d in space.items()} for _ in range(num_configs)]
    else:
        raise ValueError(f"method must be 'grid' or 'random', got {method!r}")
    out = [{n: getattr(base, n) for n in space}]
    for draw in draws:
        values = {n: _as_field(n, v) for n, v in draw.items()}
        if values not in out:
            out.append(values)
    return out


def configs_of(base: dqn.DQNConfig, values: Sequence[Mapping[str, Any]]) -> list[dqn.DQNConfig]:
    """Each candidate as a validated config (a bad value fails here, naming the field)."""
    out = []
    for v in values:
        try:
            out.append(dataclasses.replace(base, **v))
        except ValueError as err:
            raise ValueError(f"search space gives a bad config {dict(v)}: {err}") from None
    return out


# ---- the member function: train one config x seed, evaluate it robustly -------------------
@dataclasses.dataclass(frozen=True)
class Evaluation:
    """The objective's grids: per task, field -> values (the product grid), and episodes."""

    grids: Mapping[str, Mapping[str, Sequence[float]]]
    episodes: int
    seed: int


def settings_of(agent: dqn.DQN, task: int, evaluation: Evaluation) -> Any:
    """Task ``task``'s nominal model followed by its evaluation grid, one batched pytree."""
    nominal = agent.nominal(task)
    axes = evaluation.grids[agent.config.tasks[task]]
    grid = uncertainty.grid(nominal, **{k: [float(x) for x in v] for k, v in axes.items()})
    return jax.tree.map(
        lambda n, g: jnp.concatenate([jnp.asarray(n)[None], jnp.asarray(g)]), nominal, grid.params
    )


def member_fn(agent: dqn.DQN, evaluation: Evaluation) -> Callable[[jax.Array, Any], dict]:
    """``member(key_data, hyperparams) -> {task: returns (1 + settings, episodes), ...}``.

    Trains one run and evaluates its greedy policy per task on the nominal model (row 0)
    and every grid setting; ``diverged`` flags a non-finite loss during training. To be
    vmapped with ``axis_name=AXIS`` (:func:`vectorised`): the agent's conds then share
    their predicates over the members (``DQN.shared``).
    """
    agent = dataclasses.replace(agent, axis_name=AXIS)
    settings = [settings_of(agent, k, evaluation) for k in range(agent.num_tasks)]

    def member(key_data: jax.Array, hp: dqn.Hyperparams) -> dict[str, jax.Array]:
        state, metrics = agent.train(jax.random.wrap_key_data(key_data), hp)
        key = jax.random.key(evaluation.seed)
        out = {"diverged": jnp.any(metrics["nonfinite_loss"])}
        for k, (task, env) in enumerate(zip(agent.config.tasks, agent.envs, strict=True)):
            policy = agent.greedy_policy(state, k)
            out[task] = evaluate_grid(env, policy, settings[k], key, evaluation.episodes)[0]
        return out

    return member


def vectorised(member: Callable) -> Callable:
    """``member`` over a leading member axis, jitted: one compiled call for every member."""
    return jax.jit(jax.vmap(member, axis_name=AXIS))


def shard(tree: Any, devices: Sequence[jax.Device]) -> Any:
    """``tree`` placed with its leading (member) axis split over a 1-D mesh of ``devices``."""
    mesh = Mesh(np.asarray(devices), (AXIS,))
    return jax.device_put(tree, NamedSharding(mesh, PartitionSpec(AXIS)))


def to_host(tree: Any) -> Any:
    """Numpy copies of a (possibly sharded, possibly multi-host) result."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(tree, tiled=True)
    return jax.tree.map(np.asarray, tree)


def padded(n: int, multiple: int) -> int:
    """``n`` rounded up to a multiple of ``multiple``."""
    return -(-n // multiple) * multiple


def run_members(
    member: Callable,
    keys: np.ndarray,
    hps: dqn.Hyperparams,
    devices: Sequence[jax.Device] | None = None,
    compiled: Callable | None = None,
) -> dict[str, np.ndarray]:
    """Every member (leading axis of ``keys`` and ``hps``) in one call, on host.

    With ``devices``, the members are padded (repeating the last) to a multiple of the
    device count and sharded over them; the padding is dropped from the result.
    ``compiled`` reuses ``vectorised(member)`` across calls.
    """
    n = len(keys)
    fn = compiled or vectorised(member)
    inputs = (keys, hps)
    if devices is not None and len(devices) > 1:
        idx = np.minimum(np.arange(padded(n, len(devices))), n - 1)
        inputs = shard(jax.tree.map(lambda x: np.asarray(x)[idx], inputs), devices)
    return jax.tree.map(lambda x: x[:n], to_host(fn(*inputs)))


# ---- ranking ------------------------------------------------------------------------------
def return_range(task: str, max_steps: int) -> tuple[float, float]:
    """The span of an episode's return: [0, T] (CartPole) or [-T, 0] (Acrobot)."""
    ends = sorted((0.0, REWARD_PER_STEP[task] * max_steps))
    return ends[0], ends[1]


def task_summary(task: str, returns: np.ndarray, span: tuple[float, float]) -> dict[str, float]:
    """Robustness of one config on one task; ``returns`` is ``(seeds, 1 + settings, eps)``.

    The statistics are :func:`robust_options.sweep.summary`'s (the ones ``eval_sweep.py``
    reports), plus the seed spread of the grid mean and both scaled to [0, 1] by ``span``.
    """
    grid = returns[:, 1:]
    robust = sweep.summary(sweep.TaskSweep(task, {}, {}, grid, returns[:, 0]))
    lo, hi = span
    return {
        "nominal": robust["nominal_return"],
        "grid_mean": robust["grid_mean"],
        "grid_mean_seed_std": float(grid.mean(axis=(1, 2)).std()),
        "worst_case": robust["worst_case"],
        "cvar_10": robust["cvar_10"],
        "iqm": robust["iqm"],
        "score": (robust["grid_mean"] - lo) / (hi - lo),
        "worst_score": (robust["worst_case"] - lo) / (hi - lo),
    }


def summarise(
    values: Sequence[Mapping[str, Any]],
    results: Mapping[str, np.ndarray],
    spans: Mapping[str, tuple[float, float]],
) -> list[dict[str, Any]]:
    """One row per config, ranked by ``objective`` (then ``worst_score``), best first.

    ``results`` maps each task to ``(configs, seeds, 1 + settings, episodes)`` returns
    and ``diverged`` to ``(configs, seeds)``. ``objective`` is the mean over tasks of the
    grid-mean return scaled to [0, 1] by ``spans``; ``worst_score`` the same of the
    worst setting's mean return.
    """
    rows = []
    for i, v in enumerate(values):
        per_task = {t: task_summary(t, results[t][i], span) for t, span in spans.items()}
        row: dict[str, Any] = {"config": i, "is_base": i == 0, **v}
        row["objective"] = float(np.mean([s["score"] for s in per_task.values()]))
        row["worst_score"] = float(np.mean([s["worst_score"] for s in per_task.values()]))
        for task, s in per_task.items():
            row.update({f"{task}/{k}": x for k, x in s.items() if "score" not in k})
        row["diverged_seeds"] = int(np.sum(results["diverged"][i]))
        rows.append(row)
    rows.sort(key=lambda r: (-r["objective"], -r["worst_score"], r["config"]))
    return [{"rank": k + 1, **r} for k, r in enumerate(rows)]


def _cell(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def markdown(rows: Sequence[Mapping[str, Any]], fields: Sequence[str], tasks: Sequence[str]) -> str:
    """The ranked table: searched values, objective, worst case, per-task grid and nominal."""
    head = ["rank", "config", *fields, "objective", "worst score"]
    for t in tasks:
        head += [f"{t} grid mean ± seed sd", f"{t} worst", f"{t} nominal"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        name = f"{r['config']} (base)" if r["is_base"] else str(r["config"])
        cells = [str(r["rank"]), name, *(_cell(r[f]) for f in fields)]
        cells += [f"{r['objective']:.3f}", f"{r['worst_score']:.3f}"]
        for t in tasks:
            cells += [
                f"{r[f'{t}/grid_mean']:.1f} ± {r[f'{t}/grid_mean_seed_std']:.1f}",
                f"{r[f'{t}/worst_case']:.1f}",
                f"{r[f'{t}/nominal']:.1f}",
            ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def train_args(config: dqn.DQNConfig) -> list[str]:
    """``train.py`` flags that rebuild ``config``: ``--algo`` and every non-default field."""
    default = dqn.DQNConfig()
    args = ["--algo", config.algo]
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if f.name == "algo" or value == getattr(default, f.name):
            continue
        flag = "--" + f.name.replace("_", "-")
        if isinstance(value, bool):
            args.append(flag if value else "--no-" + flag[2:])
        elif isinstance(value, tuple):
            args += [flag, *map(str, value)]
        else:
            args += [flag, "none" if value is None else repr(value)]
    return args


# ---- the driver: chunks, resume, outputs ----------------------------------------------------
RESULTS_CSV, RESULTS_MD = "results.csv", "results.md"
BEST_JSON, BEST_ARGS = "best_config.json", "best_config.args"


@dataclasses.dataclass(frozen=True)
class Search:
    """What a search is: everything that decides its results (saved in config.json).

    Attributes:
      base: the config every candidate starts from (static fields shared); candidate 0.
      space: the searched fields.
      method: ``"grid"`` or ``"random"``.
      num_configs: random draws (``random`` only).
      search_seed: seed of the draws.
      seeds: training seeds per config; seed ``j`` is key ``j`` of
        ``jax.random.split(jax.random.key(seed), seeds)``, as in ``train.py``.
      seed: the base training seed.
      evaluation: the objective's grids and episodes.
    """

    base: dqn.DQNConfig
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
            "algo": self.base.algo,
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
    agent = dqn.make_train(search.base)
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
    hps = dqn.stack_hyperparams(configs)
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
        log(f"[call {call}/{num_calls}] configs {ids[0]}-{ids[-1]} done; {len(done)}/"
            f"{len(configs)} configs, {time.perf_counter() - tic:.0f} s")  # fmt: skip
    results = {k: np.stack([done[i][k] for i in range(len(configs))]) for k in done[0]}
    spans = {
        t: return_range(t, int(agent.nominal(k).max_steps_in_episode))
        for k, t in enumerate(search.base.tasks)
    }
    rows = summarise(values, results, spans)
    if writer:
        write_outputs(out, rows, configs, list(search.space), search.base.tasks)
    return rows


def write_outputs(
    out: str,
    rows: Sequence[Mapping[str, Any]],
    configs: Sequence[dqn.DQNConfig],
    fields: Sequence[str],
    tasks: Sequence[str],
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
        f.write(" ".join(train_args(best)) + "\n")
