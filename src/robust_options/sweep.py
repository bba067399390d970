"""Robustness sweeps: every seed of a saved run, over grids of models x episodes.

The paper evaluates each learned policy over 100 episodes per parameter setting of its
task's grid (``envs.TASKS[task].grid``: pole half-lengths 0.5-5.0 m for CartPole, link-1
masses 1.0-5.5 kg for Acrobot; :func:`paper_grid`). A sweep of one run is one jitted
``vmap`` over seeds x settings x episodes (``evaluate_grid`` inside a ``vmap`` over the
seeds' states), chunked over the settings when ``seeds x settings x episodes`` exceeds
``max_batch``. Every agent is evaluated with the same key, so episode ``e`` starts from
the same state for every agent and setting (common random numbers).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import numpy as np

from robust_options import envs, stats
from robust_options.algorithm import Algorithm
from robust_options.envs import sets, specs
from robust_options.evaluate import evaluate_grid


def paper_grid(task: str) -> dict[str, np.ndarray]:
    """A task's evaluation grid, ``{field: values}``, from its spec (``envs.TASKS``; read
    at call time, so tasks added by ``envs.register`` have theirs)."""
    if task not in envs.TASKS:
        raise ValueError(f"no evaluation grid for {task!r}; tasks are {sorted(envs.TASKS)}")
    spec = envs.TASKS[task]
    return {spec.field: np.asarray(spec.grid, np.float64)}


def parse_grid(spec: str) -> tuple[str, dict[str, np.ndarray]]:
    """``"TASK:field=lo:hi:n[,field=v1/v2/...]"`` -> ``(task, {field: values})``.

    ``lo:hi:n`` is ``n`` evenly spaced values; ``v1/v2/...`` an explicit list; several
    fields make the product grid (:func:`robust_options.envs.specs.parse_spec`).
    """
    return specs.parse_spec(spec)


@dataclasses.dataclass(frozen=True)
class TaskSweep:
    """The returns of every seed of one run on one task's grid.

    Attributes:
      task: environment name.
      axes: field -> the grid's values along that field.
      settings: field -> value of each setting (the product grid, flattened).
      returns: ``(seeds, settings, episodes)`` undiscounted returns.
      nominal: ``(seeds, episodes)`` returns in the nominal model.
    """

    task: str
    axes: Mapping[str, np.ndarray]
    settings: Mapping[str, np.ndarray]
    returns: np.ndarray
    nominal: np.ndarray


def _chunks(num_settings: int, per_setting: int, max_batch: int) -> int:
    """Settings per compiled call so that one call holds at most ``max_batch`` episodes."""
    return max(1, min(num_settings, max_batch // max(1, per_setting)))


def evaluate_run(
    algorithm: Algorithm,
    state: Any,
    task: str,
    axes: Mapping[str, Sequence[float]],
    *,
    episodes: int,
    seed: int,
    max_batch: int = 1 << 18,
) -> TaskSweep:
    """Evaluates every seed of a run on ``task`` over the product grid of ``axes``."""
    if task not in algorithm.tasks:
        raise ValueError(f"this run learned {list(algorithm.tasks)}, not {task!r}")
    index = algorithm.tasks.index(task)
    env = envs.make(task)
    nominal = algorithm.sets[task].nominal
    grid = sets.grid(nominal, **{k: list(map(float, v)) for k, v in axes.items()})
    num_seeds = jax.tree.leaves(state)[0].shape[0]
    settings_per_call = _chunks(len(grid) + 1, num_seeds * episodes, max_batch)
    key = jax.random.key(seed)

    def one_seed(seed_state: Any, params: Any) -> jax.Array:
        policy = algorithm.policy(seed_state, index)
        return evaluate_grid(env, policy, params, key, episodes)[0]

    sweep = jax.jit(jax.vmap(one_seed, in_axes=(0, None)))
    everything = jax.tree.map(
        lambda n, g: np.concatenate([np.asarray(n)[None], np.asarray(g)]), nominal, grid.params
    )
    total = len(grid) + 1
    pieces = []
    for start in range(0, total, settings_per_call):
        idx = np.minimum(np.arange(start, start + settings_per_call), total - 1)  # pad: no retrace
        chunk = jax.tree.map(lambda x, idx=idx: x[idx], everything)
        pieces.append(np.asarray(sweep(state, chunk))[:, : total - start])
    returns = np.concatenate(pieces, axis=1)
    return TaskSweep(
        task=task,
        axes={k: np.asarray(v, np.float64) for k, v in axes.items()},
        settings=dict(grid.values),
        returns=returns[:, 1:],
        nominal=returns[:, 0],
    )


def summary(sweep: TaskSweep, seed: int = 0) -> dict[str, float]:
    """The robustness summary of one run on one task (see README, "Sweeps")."""
    per_setting = sweep.returns.mean(axis=2)  # (seeds, settings)
    curve = per_setting.mean(axis=0)
    per_seed = per_setting.mean(axis=1)
    lo, hi = stats.bootstrap_ci(per_seed, seed=seed)
    return {
        "nominal_return": float(sweep.nominal.mean()),
        "grid_mean": float(per_setting.mean()),
        "worst_case": float(curve.min()),
        "cvar_10": stats.cvar(sweep.returns, 0.1),
        "solved_fraction": float(np.mean(curve >= envs.TASKS[sweep.task].solved)),
        "iqm": stats.iqm(per_seed),
        "iqm_ci_low": lo,
        "iqm_ci_high": hi,
        "seeds": int(sweep.returns.shape[0]),
    }


@dataclasses.dataclass(frozen=True)
class Regret:
    """The swept agents' regret on one task's grid, against a reference run.

    Attributes:
      reference: ``(settings,)`` the reference run's mean return (over its seeds and the
        episodes every agent shares).
      best: ``(settings,)`` the highest mean return at each setting among the reference and
        every agent.
      per_agent: agent -> ``(seeds, settings)``, ``best`` minus the seed's mean return.
    """

    reference: np.ndarray
    best: np.ndarray
    per_agent: Mapping[str, np.ndarray]


def regret(sweeps: Mapping[str, TaskSweep], reference: TaskSweep) -> Regret:
    """Each agent's regret at every setting of one task's grid: the best mean return there
    among the reference run and every agent swept with it (so a weak reference cannot hide
    a gap), minus each seed's mean return (negative where a seed beats the best mean).

    Every sweep must be on the reference's settings and episodes (the same key: common
    random numbers), which ``evaluate_run`` gives runs swept with the same arguments.
    """
    for agent, s in sweeps.items():
        same_grid = s.task == reference.task and list(s.settings) == list(reference.settings)
        same_grid = same_grid and all(
            np.array_equal(s.settings[f], reference.settings[f]) for f in s.settings
        )
        if not same_grid or s.returns.shape[1:] != reference.returns.shape[1:]:
            raise ValueError(
                f"{agent}'s sweep of {s.task} is not on the reference's grid and episodes"
            )
    ref = reference.returns.mean(axis=(0, 2))
    best = np.max([ref, *(s.returns.mean(axis=(0, 2)) for s in sweeps.values())], axis=0)
    return Regret(ref, best, {a: best - s.returns.mean(axis=2) for a, s in sweeps.items()})


def regret_summary(per_seed: np.ndarray) -> dict[str, float]:
    """The largest regret over a grid, ``(seeds, settings)`` in: of the mean over seeds,
    and of any one seed."""
    return {
        "max_regret": float(per_seed.mean(axis=0).max()),
        "worst_seed_regret": float(per_seed.max()),
    }


def tidy_rows(
    agent: str, algo: str, sweep: TaskSweep, extra: Mapping[str, np.ndarray] | None = None
) -> list[dict[str, Any]]:
    """One CSV row per (seed, setting): the agent, the setting's values, return statistics,
    and one column per ``extra`` array (``(seeds, settings)``, e.g. the regret)."""
    rows = []
    extra = extra or {}
    fields = list(sweep.settings)
    for seed in range(sweep.returns.shape[0]):
        for i in range(sweep.returns.shape[1]):
            r = sweep.returns[seed, i]
            rows.append(
                {
                    "agent": agent,
                    "algo": algo,
                    "seed": seed,
                    "task": sweep.task,
                    **{f: float(sweep.settings[f][i]) for f in fields},
                    "mean_return": float(r.mean()),
                    "std_return": float(r.std()),
                    "min_return": float(r.min()),
                    "max_return": float(r.max()),
                    "episodes": int(r.size),
                    **{name: float(values[seed, i]) for name, values in extra.items()},
                }
            )
    return rows
