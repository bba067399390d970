"""The audit's protocol: search, shortlist, race, fresh evaluation, per seed of a run.

Because the search (:mod:`~robust_options.audit.box_search`) selects on its own episodes, its
best score is biased low (the winner's curse), and where the true returns of distant
models differ by less than the search's noise it may single out a lucky one. The audit
therefore chooses in two more steps, each on episodes no earlier step saw
(:func:`audit_keys`):

1. *validate*: the :data:`SHORTLIST` best distinct models of the search and the
   comparison grid's worst are re-scored on ``validation_episodes`` other episodes, the
   :data:`FINALISTS` worst there on ``final_episodes`` more (two rounds of a race, as in
   successive halving, :func:`_race`), and the worst of those over all their validation
   episodes is the model found (on flat stretches of a range the search's means differ by
   less than their noise, and a rare failed episode moves a mean by more than the
   differences between models);
2. *report*: that model is re-evaluated on ``fresh_episodes`` other (fresh) episodes,
   whose mean and 95% percentile-bootstrap interval are the audit's answer.

Beside it, the worst model of the box's per-axis grid (as benchmarks grid it; the
search's first models, so scored on its episodes) is re-evaluated on the same fresh
episodes.

With a :class:`~robust_options.audit.scoring.Reference` run, the audit searches for each
seed's model of largest regret instead: every stage, budget and key as above, on the
scores of :func:`~robust_options.audit.scoring.regret_scores` (the seed's return minus
the reference's mean over its seeds, episode by episode), and the model found is reported
with the seed's fresh return, the reference's on the same fresh episodes and the regret
(:class:`~robust_options.audit.results.SeedRegret`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from robust_options import stats
from robust_options.algorithm import Algorithm
from robust_options.audit.box_search import (
    POPULATION,
    STARTS,
    SearchResult,
    best_distinct,
    check_budget,
    search,
    unit_grid,
)
from robust_options.audit.results import ReferenceRun, SeedAudit, SeedRegret, TaskAudit
from robust_options.audit.scoring import (
    LANES,
    Reference,
    Returns,
    Scorer,
    StageCount,
    check_tie_mass,
    default_devices,
    reference_returns_fn,
    regret_scores,
    return_floor,
    returns_fn,
    stage_scorer,
)
from robust_options.audit.table import caption, found_table, markdown
from robust_options.envs.boxes import Box
from robust_options.evaluate import check_devices

DEFAULT_BUDGET = 320  # models per seed: 10 batches of STARTS * POPULATION = 32
# Episodes per candidate: with fewer, the search selects on episode noise (its worst
# model's search mean falls far below the same model's fresh mean).
SEARCH_EPISODES = 32
GRID_POINTS = 10  # per axis, the benchmarks' grid, as long as it fits in half the budget
SHORTLIST = 8  # the search's best distinct models, re-scored on validation episodes
SHORTLIST_SPACING = 0.05  # unit-cube max-norm between shortlisted models
VALIDATION_EPISODES = 256  # per shortlisted model: a small share of the search's episodes
# The validation's worst, re-scored on more episodes (a race's second round): where rare
# failed episodes fall, a validation mean's standard error exceeds the differences
# between the models the choice is made among.
FINALISTS = 3
FINAL_EPISODES = 768
FRESH_EPISODES = 100  # the reported model's, and the grid's worst's


class AuditKeys(NamedTuple):
    """The five independent streams of an audit."""

    search: jax.Array  # the search's episodes
    validation: jax.Array  # the shortlist's episodes
    final: jax.Array  # the finalists' further episodes (folded from ``validation``)
    fresh: jax.Array  # the reported episodes
    search_noise: jax.Array  # the search's own randomness (draws, CMA-ES)


def audit_keys(seed: int) -> AuditKeys:
    """The keys of an audit with ``seed``, split from ``jax.random.key(seed)``."""
    search, validation, fresh, search_noise = jax.random.split(jax.random.key(seed), 4)
    return AuditKeys(search, validation, jax.random.fold_in(validation, 1), fresh, search_noise)


def grid_points(box: Box, budget: int) -> int:
    """Points per axis of the comparison grid: :data:`GRID_POINTS` (the benchmarks' 10)
    when ``10^d`` models fit in half the ``budget``, else the most that do (at least 2),
    so that the grid, which the search scores first, takes at most half its budget."""
    n = GRID_POINTS
    while n > 2 and n**box.dims > budget // 2:
        n -= 1
    return n


def _checked_devices(
    algorithm: Algorithm,
    task: str,
    budget: int,
    lanes: int | None,
    devices: int | None,
    tie_mass: float | None,
    stage_sizes: Mapping[str, int],
) -> int:
    """Refuses bad settings before any work, naming the bad one; the devices to use
    (``None``: :func:`~robust_options.audit.scoring.default_devices`)."""
    check_budget(budget)
    if lanes is not None and (isinstance(lanes, bool) or not isinstance(lanes, int) or lanes < 1):
        raise ValueError(f"lanes must be an integer >= 1 or None, got {lanes!r}")
    devices = default_devices(lanes) if devices is None else devices
    check_devices(devices)
    for name, n in stage_sizes.items():
        if n < 1:
            raise ValueError(f"{name} must be >= 1, got {n}")
    if task not in algorithm.tasks:
        raise ValueError(f"this run learned {list(algorithm.tasks)}, not {task!r}")
    check_tie_mass(tie_mass)
    return devices


def _check_reference(reference: Reference | None, task: str, tie_mass: float | None) -> None:
    """An audit by regret needs a reference that learned ``task``, and scores every model
    on every episode: halving (``tie_mass``) ties returns on the task's floor, which a
    difference of returns has not."""
    if reference is None:
        return
    learned = list(reference.algorithm.tasks)
    if task not in learned:
        raise ValueError(f"the reference run {reference.run} learned {learned}, not {task!r}")
    if tie_mass is not None:
        raise ValueError(
            f"an audit by regret scores every model on every episode; got tie_mass={tie_mass!r} "
            f"with the reference run {reference.run} (give tie_mass=None)"
        )


def _search_from_grid(
    score: Callable[[np.ndarray], np.ndarray],
    box: Box,
    num_seeds: int,
    budget: int,
    key: jax.Array,
    points_per_axis: int,
    search_settings: Mapping[str, Any],
) -> tuple[SearchResult, np.ndarray]:
    """The search, started from the comparison grid (``points_per_axis`` per field), and
    per seed the index of the grid's worst among its first scores (all of the grid unless
    ``2^d`` exceeds the budget). Starting there, a bad region the grid reaches is refined,
    not missed, and the grid's scores are the search's first ones."""
    grid = unit_grid(box.dims, points_per_axis)
    found = search(score, box, num_seeds, budget, key, first=grid, **search_settings)
    grid_scores = found.scores[:, : len(grid)]
    log = search_settings.get("log")
    if log:
        shown = np.round(grid_scores.min(axis=1), 2).tolist()
        log(f"grid of {points_per_axis}^{box.dims}: worst per seed {shown}")
    return found, np.argmin(grid_scores, axis=1)


def _shortlist(found: SearchResult, count: int, grid_worst: np.ndarray) -> np.ndarray:
    """``(seeds, count + 1)`` indices into the search's history: its ``count`` best
    distinct models, then the grid's worst. The grid's worst is validated beside them, so
    the model found is at least as bad as it on the validation episodes, also where the
    search's noise ranked a neighbour of it first and the spacing left it out."""
    best = best_distinct(found.unit, found.scores, count, SHORTLIST_SPACING)
    return np.concatenate([best, grid_worst[:, None]], axis=1)


def _race(
    score: Scorer,
    candidates: np.ndarray,
    keys: AuditKeys,
    finalists: int,
    validation_episodes: int,
    final_episodes: int,
) -> tuple[np.ndarray, np.ndarray, int]:
    """The validation's two rounds, as in successive halving: every candidate
    (``(seeds, m, d)``) on ``validation_episodes`` episodes, the ``finalists`` worst
    there on ``final_episodes`` more. Per seed, the index of the candidate whose mean over
    all its episodes is lowest and that mean; and the number of finalists raced.
    ``score`` is :func:`~robust_options.audit.scoring.stage_scorer`'s."""
    validation, counted = score("validation", candidates, keys.validation, validation_episodes)
    final = np.argsort(validation, axis=1, kind="stable")[:, : min(finalists, candidates.shape[1])]
    more, more_counted = score(
        "final", np.take_along_axis(candidates, final[..., None], 1), keys.final, final_episodes
    )
    counted = np.take_along_axis(counted, final, 1)
    pooled = np.take_along_axis(validation, final, 1) * counted + more * more_counted
    pooled = pooled / (counted + more_counted)
    rows = np.arange(candidates.shape[0])
    pick = np.argmin(pooled, axis=1)
    return final[rows, pick], pooled[rows, pick], final.shape[1]


def _mean_and_ci(returns: np.ndarray, seed: int) -> tuple[float, tuple[float, float]]:
    """Mean of one model's fresh returns and its 95% percentile-bootstrap interval."""
    return float(returns.mean()), stats.bootstrap_ci(returns, np.mean, seed=seed)


def _fresh_returns(
    returns: Returns,
    state: Any,
    candidates: np.ndarray,
    chosen: np.ndarray,
    key: jax.Array,
    episodes: int,
) -> np.ndarray:
    """``(seeds, 2, episodes)``: the chosen candidate's returns and the grid's worst's
    (the last candidate's) on ``split(key, episodes)``, episodes no earlier step saw."""
    models = np.stack([candidates[np.arange(len(chosen)), chosen], candidates[:, -1]], axis=1)
    return np.asarray(returns(state, jnp.asarray(models), jax.random.split(key, episodes)))


def _seed_audits(
    box: Box,
    found: SearchResult,
    listed: np.ndarray,
    candidates: np.ndarray,
    chosen: np.ndarray,
    validation_return: np.ndarray,
    fresh: np.ndarray,
    seed: int,
) -> list[SeedAudit]:
    """Each seed's audit: ``listed`` (:func:`_shortlist`'s, the grid's worst last) and
    their ``candidates`` values, the race's ``chosen`` and its ``validation_return``, and
    ``fresh``, ``(seeds, 2, episodes)``, the chosen model's and the grid's worst's fresh
    returns; ``seed`` is the audit's (its bootstrap's too)."""
    out = []
    for s, c in enumerate(chosen):
        mean, ci = _mean_and_ci(fresh[s, 0], seed)
        grid_mean, grid_ci = _mean_and_ci(fresh[s, 1], seed)
        out.append(
            SeedAudit(
                seed=s,
                worst=dict(zip(box.fields, candidates[s, c].tolist(), strict=True)),
                search_return=float(found.scores[s, listed[s, c]]),
                validation_return=float(validation_return[s]),
                fresh_return=mean,
                fresh_ci=ci,
                grid_worst=dict(zip(box.fields, candidates[s, -1].tolist(), strict=True)),
                grid_search_return=float(found.scores[s, listed[s, -1]]),
                grid_fresh_return=grid_mean,
                grid_fresh_ci=grid_ci,
                evaluations=int(found.progress[-1][s, 0]),
                progress=np.stack([p[s] for p in found.progress]),
                searched=box.values_at_unit(found.unit[s]),
                searched_returns=found.scores[s],
            )
        )
    return out


def _seed_regrets(fresh: np.ndarray, reference_fresh: np.ndarray, seed: int) -> list[SeedRegret]:
    """Each seed's regret on the fresh episodes: ``fresh`` and ``reference_fresh`` are
    ``(seeds, 2, episodes)``, the seed's and the reference's returns (the chosen model's,
    then the grid's worst's), paired by episode; ``seed`` is the bootstrap's."""
    out = []
    for mine, theirs in zip(
        fresh.astype(np.float64), reference_fresh.astype(np.float64), strict=True
    ):
        regret, ci = _mean_and_ci(theirs[0] - mine[0], seed)
        grid_regret, grid_ci = _mean_and_ci(theirs[1] - mine[1], seed)
        out.append(
            SeedRegret(
                reference_fresh_return=float(theirs[0].mean()),
                fresh_regret=regret,
                fresh_regret_ci=ci,
                grid_reference_fresh_return=float(theirs[1].mean()),
                grid_fresh_regret=grid_regret,
                grid_fresh_regret_ci=grid_ci,
            )
        )
    return out


def _log_race(
    log: Callable[[str], None],
    validation_return: np.ndarray,
    stages: Mapping[str, StageCount],
    halved: bool,
    shortlist: int,
    episodes: tuple[int, int],
    raced: int,
) -> None:
    """The race's line: each seed's worst pooled mean over the validation and final
    ``episodes``; with halving, the share of each stage's models scored on every episode."""
    shown = np.round(validation_return.astype(np.float64), 2).tolist()
    log(
        f"shortlist of {shortlist} and the grid's worst on {episodes[0]} validation "
        f"episodes, their worst {raced} on {episodes[1]} more: worst per seed "
        f"{shown}"
    )
    if halved:
        log(
            "scored on every episode of their stage (tied), of all scored: "
            + ", ".join(f"{stage} {c.whole}/{c.models}" for stage, c in stages.items())
        )


def audit_run(
    algorithm: Algorithm,
    state: Any,
    task: str,
    box: Box,
    *,
    budget: int = DEFAULT_BUDGET,
    search_episodes: int = SEARCH_EPISODES,
    fresh_episodes: int = FRESH_EPISODES,
    shortlist: int = SHORTLIST,
    validation_episodes: int = VALIDATION_EPISODES,
    finalists: int = FINALISTS,
    final_episodes: int = FINAL_EPISODES,
    tie_mass: float | None = None,
    seed: int = 0,
    population: int = POPULATION,
    starts: int = STARTS,
    lanes: int | None = LANES,
    devices: int | None = None,
    reference: Reference | None = None,
    log: Callable[[str], None] | None = None,
) -> TaskAudit:
    """Audits every seed of a saved run on ``task`` over ``box``: the module doc's steps.

    Per seed: the search (``budget`` models, ``search_episodes`` episodes each), the
    ``shortlist`` and the grid's worst on ``validation_episodes``, the ``finalists`` worst
    there on ``final_episodes`` more, their worst on ``fresh_episodes``. ``tie_mass``
    (e.g. :data:`~robust_options.audit.scoring.TIE_MASS`) halves a stage where returns
    vary (:func:`~robust_options.audit.scoring.stage_scorer`). The same ``seed`` gives the
    same audit (:func:`audit_keys`), and so do other ``lanes`` (episodes side by side per
    seed; ``None``: all) and ``devices`` (default: all, at most ``lanes``): they lay the
    same episodes out otherwise (:func:`~robust_options.evaluate.evaluate_grid`). With a
    ``reference`` run (which must have learned ``task``; no ``tie_mass``), every stage
    minimises the seed's return minus the reference's instead, searching for the largest
    regret (the module doc). ``log`` gets a line per step, and last the answer as a table
    (:func:`~robust_options.audit.table.found_table`).
    """
    sizes = {
        "search_episodes": search_episodes,
        "fresh_episodes": fresh_episodes,
        "shortlist": shortlist,
        "validation_episodes": validation_episodes,
        "finalists": finalists,
        "final_episodes": final_episodes,
    }
    devices = _checked_devices(algorithm, task, budget, lanes, devices, tie_mass, sizes)
    _check_reference(reference, task, tie_mass)
    tic = time.perf_counter()
    num_seeds, keys = jax.tree.leaves(state)[0].shape[0], audit_keys(seed)
    returns = scores = returns_fn(algorithm, task, box, lanes, devices)
    if reference is not None:
        theirs = reference_returns_fn(reference.algorithm, task, box, lanes, devices)
        scores = regret_scores(returns, theirs, reference.state)
        if log:
            log(
                f"by regret against {reference.run}: each score is the seed's return minus "
                "the reference's, the lowest the largest regret"
            )
    stages: dict[str, StageCount] = {}
    score = stage_scorer(scores, state, return_floor(task, box), tie_mass, stages)
    n = grid_points(box, budget)
    found, grid_worst = _search_from_grid(
        lambda values: score("search", values, keys.search, search_episodes)[0],
        box,
        num_seeds,
        budget,
        keys.search_noise,
        n,
        {"population": population, "starts": starts, "log": log},
    )
    listed = _shortlist(found, shortlist, grid_worst)
    # As scored (float32), like every model: the values reported are the models evaluated.
    candidates = box.values_at_unit(np.take_along_axis(found.unit, listed[..., None], axis=1))
    chosen, validation_return, raced = _race(
        score, candidates, keys, finalists, validation_episodes, final_episodes
    )
    if log:
        _log_race(
            log,
            validation_return,
            stages,
            tie_mass is not None,
            shortlist,
            (validation_episodes, final_episodes),
            raced,
        )
    fresh = _fresh_returns(returns, state, candidates, chosen, keys.fresh, fresh_episodes)
    seeds = _seed_audits(box, found, listed, candidates, chosen, validation_return, fresh, seed)
    described = None
    if reference is not None:
        theirs_fresh = _fresh_returns(
            theirs, reference.state, candidates, chosen, keys.fresh, fresh_episodes
        )
        seeds = [
            dataclasses.replace(a, regret=r)
            for a, r in zip(seeds, _seed_regrets(fresh, theirs_fresh, seed), strict=True)
        ]
        described = ReferenceRun(
            reference.run, reference.algo, jax.tree.leaves(reference.state)[0].shape[0]
        )
    result = TaskAudit(
        task=task,
        box=box,
        grid_points=n,
        seeds=seeds,
        budget=budget,
        search_episodes=search_episodes,
        fresh_episodes=fresh_episodes,
        shortlist=shortlist,
        validation_episodes=validation_episodes,
        finalists=raced,
        final_episodes=final_episodes,
        tie_mass=tie_mass,
        stages=stages,
        lanes=lanes,
        devices=devices,
        key_seed=seed,
        wall_s=time.perf_counter() - tic,
        reference=described,
    )
    if log:
        log(f"the model found per seed ({caption(result)}):\n" + markdown(found_table(result)))
    return result
