"""Adversarial robustness audit: the worst fixed model of a box, searched, not gridded.

Robust-RL benchmarks state a policy's worst case as the minimum over a grid of about 10
values per field (10^4 models in 4-D), and between grid points the true worst case can
hide. A model here is a pure function of its params, so the audit searches a
:class:`~robust_options.envs.uncertainty.Box` for the model in which a saved policy
does worst (nature fixes the model for the whole episode):

    p* = argmin_{p in box} J(pi, p),   J(pi, p) = mean return of pi's episodes in model p.

The search runs in the box's unit cube ``[0, 1]^d`` (:func:`search`): first it explores
(the box's per-axis comparison grid, its ends included, then random draws, half their
mass on the box's faces: half the budget), then it refines with CMA-ES (Hansen 2016,
"The CMA Evolution Strategy: A Tutorial"; evosax's ``CMA_ES``), several instances per
seed, each started at one of the best distinct points explored, each candidate clipped
into the cube (the Euclidean projection onto the box) before it is scored and told. The
grid matters: the worst model of monotone physics (a longer pole, a heavier link) is
often a corner, which a clipped search reaches only by chance; and often it lies on a
face in the interior band of one field (a heavy cart and a weak push at a short pole),
which uniform draws reach a few times in 10^4. The exploration's share matters because
returns over a box are multimodal at the level of their noise (a policy can fail in an
interior band of pole lengths, at a corner, and where a heavy cart meets a weak push),
and CMA-ES refines around the points it starts from: a bad region no explored point
falls in stays unvisited. So the instances alternate two initial steps (:data:`STEPS`),
a local refinement of the best start and a wider search around the next. A batch is one
jitted call: every seed's candidates, each scored by the mean return of the *same*
``search_episodes`` episode keys (common random numbers: two candidates differ only by
their params, so the search compares models, not episode noise).

Every model is scored on every episode of its stage. ``tie_mass=`` halves where returns
vary instead (:func:`stage_scorer`): a model is scored on the first half of the stage's
episodes, and on the rest only where those returns are nearly all one value above the
task's floor (:func:`tied`), where a policy's rare failures decide the mean and half the
episodes may hold none of them. It is faster where returns vary, but on flat stretches of
a 1-D range it picks a model a little better than a dense grid's worst more often
(BENCHMARKS.md, "Audit").

Because the search selects on its own episodes, its best score is biased low (the
winner's curse), and where the true returns of distant models differ by less than the
search's noise it may single out a lucky one. The audit therefore chooses in two more
steps, each on episodes no earlier step saw:

1. *validate*: the :data:`SHORTLIST` best distinct models of the search and the
   comparison grid's worst are re-scored on ``validation_episodes`` other episodes, the
   :data:`FINALISTS` worst there on ``final_episodes`` more (two rounds of a race, as in
   successive halving), and the worst of those over all their validation episodes is the
   model found (on flat stretches of a range, such as Acrobot's heavy end, the search's
   32-episode means differ by less than their noise; a rare failed episode moves a
   100-episode mean by several returns);
2. *report*: that model is re-evaluated on ``fresh_episodes`` other (fresh) episodes,
   whose mean and 95% percentile-bootstrap interval are the audit's answer.

Beside it, the worst model of the box's per-axis grid (as benchmarks grid it; the
search's first models, so scored on its episodes) is re-evaluated on the same fresh
episodes.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import itertools
import json
import os
import textwrap
import time
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from robust_options import envs, stats
from robust_options.envs.uncertainty import Box
from robust_options.evaluate import check_devices, evaluate_episodes, replicated
from robust_options.trainer import Built

POPULATION = 8  # candidates per CMA-ES instance and generation: CMA-ES's 4 + 3 ln d in 4-D
STARTS = 4  # CMA-ES instances per seed, from different explored points
# The budget's fraction spent exploring (the grid, then random draws). Returns over a box
# are multimodal at the level of their noise, with bad regions of a few percent of it: a
# fifth of the budget explored missed some on CartPole that 10^4 random models found.
EXPLORE = 0.5
DEFAULT_BUDGET = 320  # models per seed: 10 batches of 32
# Episodes per candidate: with 16, the search's worst was 8-26 returns below its fresh
# mean on CartPole (selection on noise); 32 at half the budget finds worse fresh models.
SEARCH_EPISODES = 32
# The CMA-ES instances' initial steps in the unit cube, in turn over the starts (best
# first): a local refinement of the best explored point, a wider search around the next,
# the two regimes of BIPOP-CMA-ES (Hansen 2009) side by side instead of in restarts.
STEPS = (0.1, 0.3)
GRID_POINTS = 10  # per axis, the benchmarks' grid, as long as it fits in half the budget
SHORTLIST = 8  # the search's best distinct models, re-scored on validation episodes
VALIDATION_EPISODES = 256  # per shortlisted model: a fifth of the search's episodes
# The validation's worst, re-scored on more episodes (a race's second round): where
# Acrobot's rare failed episodes (-500) fall, a 256-episode mean's standard error reaches
# 5 returns, more than the differences between the models the choice is made among.
FINALISTS = 3
FINAL_EPISODES = 768
# Halving where returns vary (``audit_run(..., tie_mass=TIE_MASS)``, :func:`stage_scorer`):
# a model is scored on the first half of a stage's episodes, and on all of them where this
# share of that half's returns is one value above the task's floor. Near the cap
# (CartPole's 200) a policy failing one episode in a few hundred scores 200 on most models
# of 16 episodes, and the search would rank ties.
TIE_MASS = 0.9
STARTS_SPACING = 0.1  # unit-cube max-norm between CMA-ES starting points
SHORTLIST_SPACING = 0.05  # the same between shortlisted models
# Episodes stepped side by side per seed (evaluate_grid's work queue): a finished lane
# starts the next episode, so Acrobot's rare 500-step episodes do not hold a whole batch.
# The best count is the hardware's: ``audit_run(..., lanes=)``. The lanes are split over
# the devices (``devices=``; :func:`default_devices`).
LANES = 256
# A stage of more episodes than ``lanes`` runs as a queue about this many episodes deep
# (:func:`queue_width`): each lane's last episode, which the others wait for, is then a
# small share of its work. A deeper queue steps fewer lanes for more steps: this depth is
# a 2-core CPU's best (BENCHMARKS.md, "Audit").
QUEUE_DEPTH = 32


@dataclasses.dataclass(frozen=True)
class SeedAudit:
    """The audit of one seed's policy.

    Attributes:
      seed: the seed's index in the run.
      worst: the worst model found, field -> value: of the search's shortlist and the
        grid's worst, the one with the lowest mean return on the validation episodes
        (the finalists' on theirs and their further ones).
      search_return: its mean return on the search's episodes (biased low: shortlisted
        there).
      validation_return: its mean return on the validation and further episodes (biased
        low: chosen there).
      fresh_return, fresh_ci: its mean return on fresh episodes and a 95% interval.
      grid_worst, grid_search_return, grid_fresh_return, grid_fresh_ci: the same for the
        worst model of the comparison grid (selected on the search's episodes).
      evaluations: models scored by the search (the budget).
      progress: ``(evaluations so far, best-so-far search return)`` after each batch.
    """

    seed: int
    worst: dict[str, float]
    search_return: float
    validation_return: float
    fresh_return: float
    fresh_ci: tuple[float, float]
    grid_worst: dict[str, float]
    grid_search_return: float
    grid_fresh_return: float
    grid_fresh_ci: tuple[float, float]
    evaluations: int
    progress: np.ndarray


@dataclasses.dataclass(frozen=True)
class TaskAudit:
    """Every seed of one run audited on one task's box: its seeds' audits, the protocol
    (``tie_mass``: see :func:`stage_scorer`) and what each stage scored (``stages``:
    ``"search"``, ``"validation"``, ``"final"``)."""

    task: str
    box: Box
    grid_points: int
    seeds: list[SeedAudit]
    budget: int
    search_episodes: int
    fresh_episodes: int
    shortlist: int
    validation_episodes: int
    finalists: int
    final_episodes: int
    tie_mass: float | None
    stages: dict[str, StageCount]
    lanes: int | None
    devices: int
    key_seed: int
    wall_s: float


def check_tie_mass(tie_mass: float | None) -> None:
    """``tie_mass`` is a share of a stage's episodes, in ``(0, 1]``, or ``None``."""
    if tie_mass is not None and (isinstance(tie_mass, bool) or not 0 < tie_mass <= 1):
        raise ValueError(f"tie_mass must be in (0, 1] or None, got {tie_mass!r}")


def check_budget(budget: int) -> None:
    """A budget is a number of model evaluations per seed, at least 1."""
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise ValueError(f"the audit's budget must be an integer >= 1, got {budget!r}")


def grid_points(box: Box, budget: int) -> int:
    """Points per axis of the comparison grid: :data:`GRID_POINTS` (the benchmarks' 10)
    when ``10^d`` models fit in half the ``budget``, else the most that do (at least 2),
    so that the grid, which the search scores first, takes at most half its budget."""
    n = GRID_POINTS
    while n > 2 and n**box.dims > budget // 2:
        n -= 1
    return n


def default_devices(lanes: int | None) -> int:
    """Every device jax has (on a CPU, :func:`~robust_options.evaluate.request_cpu_devices`
    makes one per core), but no more than ``lanes``."""
    return min(jax.device_count(), lanes or jax.device_count())


def queue_width(episodes: int, lanes: int | None) -> int | None:
    """The lanes a stage of ``episodes`` episodes per seed steps side by side: all of
    them (a vmapped loop) where they fit in ``lanes``; else a queue of ``lanes``, narrowed
    to a power of two near ``episodes / QUEUE_DEPTH``. The same episodes either way: a
    queue's width changes which lane runs an episode, not its steps."""
    if lanes is None or episodes <= lanes:
        return lanes
    return min(lanes, 1 << max(0, (episodes // QUEUE_DEPTH).bit_length() - 1))


def returns_fn(
    built: Built,
    task: str,
    box: Box,
    lanes: int | None = LANES,
    devices: int = 1,
) -> Callable[[Any, jax.Array, jax.Array], jax.Array]:
    """``f(state, values, episode_keys) -> returns``: every seed's returns in its own models.

    ``state`` holds every seed (leading axis), ``values`` is ``(seeds, models, d)`` in
    the box's fields and units, ``episode_keys`` is ``(episodes,)``, one key per episode,
    the same for every seed and model (common random numbers); the returns are
    ``(seeds, models, episodes)``. One jitted ``vmap`` over seeds of
    :func:`~robust_options.evaluate.evaluate_episodes`, ``lanes`` episodes per seed
    stepped side by side at most (``None``: all of them; :func:`queue_width`), split over
    ``devices`` devices.
    """
    index = built.trainer.tasks.index(task)
    env = envs.make(task)

    def one_seed(seed_state: Any, values: jax.Array, episode_keys: jax.Array) -> jax.Array:
        policy = built.trainer.policy(seed_state, index)
        params = box.params_at(values)
        width = queue_width(values.shape[0] * episode_keys.shape[0], lanes)
        returns, _ = evaluate_episodes(
            env, policy, params, episode_keys, lanes=width, devices=devices
        )
        return returns

    f = jax.jit(jax.vmap(one_seed, in_axes=(0, 0, None)))
    if devices == 1:
        return f
    sharding = replicated(devices)
    return lambda state, values, keys: f(*jax.device_put((state, values, keys), sharding))


class StageCount(NamedTuple):
    """What one stage of an audit scored, summed over seeds."""

    models: int  # models scored
    whole: int  # of them, those scored on every episode of the stage (tied ones)
    episodes: int  # episodes run


def return_floor(task: str, box: Box) -> float:
    """The lowest return an episode of the box can have (a box varies real fields, not
    the episode cap): Acrobot's -500 at its nominal cap, CartPole's 0."""
    return envs.TASKS[task].return_range(int(box.nominal.max_steps_in_episode))[0]


def tied(returns: np.ndarray, floor: float, mass: float) -> np.ndarray:
    """``(...,)`` booleans for ``(..., episodes)`` returns: at least ``mass`` of a model's
    returns share one value, and that value is above ``floor``. Such a model's mean is
    decided by its rare other episodes (a near-perfect policy's failures), which half of
    a stage's episodes may not hold; a mode at the floor cannot be undercut by them."""
    flat = returns.reshape(-1, returns.shape[-1])
    out = np.empty(len(flat), bool)
    for i, row in enumerate(flat):
        values, counts = np.unique(row, return_counts=True)
        out[i] = counts.max() >= mass * len(row) and values[counts.argmax()] > floor
    return out.reshape(returns.shape[:-1])


def _padded_indices(chosen: np.ndarray) -> np.ndarray:
    """``(seeds, k)`` indices of each seed's ``True`` models (``chosen`` is ``(seeds, m)``),
    repeated to fill ``k``: the most any seed has, rounded up to a power of two (at most
    ``m``), so that a stage compiles for a few shapes only."""
    most = int(chosen.sum(axis=1).max())
    k = min(1 << (most - 1).bit_length(), chosen.shape[1])
    return np.stack([np.resize(np.flatnonzero(row), k) if row.any() else np.zeros(k, int)
                     for row in chosen])  # fmt: skip


def stage_scorer(
    returns: Callable[[Any, jax.Array, jax.Array], jax.Array],
    state: Any,
    floor: float,
    tie_mass: float | None,
    counts: dict[str, StageCount],
) -> Callable[[str, np.ndarray, jax.Array, int], tuple[np.ndarray, np.ndarray]]:
    """``score(stage, values, key, episodes) -> (means, episodes each)``, both
    ``(seeds, models)``: each model's mean return on the stage's episodes
    (``jax.random.split(key, episodes)``), each stage's work added to ``counts[stage]``.

    With ``tie_mass`` (halving where returns vary), a model is scored on the stream's
    first half, and on the rest too where those returns are :func:`tied` (at least
    ``tie_mass`` of them at one value above ``floor``); ``None`` scores every model on
    every episode. A near-perfect policy's models then get every episode, where one rare
    failure moves a mean, and others half of them, where the mean's noise is that of
    returns that vary anyway."""

    def score(
        stage: str, values: np.ndarray, key: jax.Array, episodes: int
    ) -> tuple[np.ndarray, np.ndarray]:
        keys = jax.random.split(key, episodes)
        half = episodes if tie_mass is None else (episodes + 1) // 2
        first = np.asarray(returns(state, jnp.asarray(values), keys[:half]))
        means, scored = first.mean(axis=2), np.full(first.shape[:2], half)
        whole = tied(first, floor, tie_mass) if half < episodes else np.zeros(means.shape, bool)
        if whole.any():
            idx = _padded_indices(whole)
            extended = jnp.asarray(np.take_along_axis(values, idx[..., None], 1))
            rest = np.asarray(returns(state, extended, keys[half:]))
            for s, row in enumerate(whole):
                models = np.flatnonzero(row)
                both = np.concatenate([first[s, models], rest[s, : len(models)]], axis=1)
                means[s, models], scored[s, models] = both.mean(axis=1), episodes
        before = counts.get(stage, StageCount(0, 0, 0))
        counts[stage] = StageCount(before.models + means.size, before.whole + int(whole.sum()),
                                   before.episodes + int(scored.sum()))  # fmt: skip
        return means, scored

    return score


@functools.cache
def _cma(num_dims: int, population: int) -> tuple[Callable, Callable, Callable]:
    """evosax's CMA-ES over ``num_dims`` unit coordinates, as ``init``, ``ask`` and
    ``tell`` jitted over a leading axis of instances (seeds x starts); cached, so that
    audits of the same shape reuse the compilations. ``ask`` returns the candidates clipped
    into the cube (the projection), and those are what ``tell`` is told."""
    from evosax.algorithms import CMA_ES

    es = CMA_ES(population_size=population, solution=jnp.zeros(num_dims))

    params = es.default_params  # its ``std_init`` is read by ``init`` only: set per instance

    def init(keys: jax.Array, means: jax.Array, steps: jax.Array) -> Any:
        def one(key: jax.Array, mean: jax.Array, std: jax.Array) -> Any:
            return es.init(key, mean, params.replace(std_init=std))

        return jax.vmap(one)(keys, means, steps)

    def ask(keys: jax.Array, generation: int, state: Any) -> tuple[jax.Array, ...]:
        keys = jax.vmap(lambda k: jax.random.fold_in(k, generation))(keys)
        unit, state = jax.vmap(lambda k, s: es.ask(k, s, params))(keys, state)
        return keys, jnp.clip(unit, 0.0, 1.0), state

    def tell(keys: jax.Array, unit: jax.Array, fitness: jax.Array, state: Any) -> Any:
        told = jax.vmap(lambda k, u, f, s: es.tell(k, u, f, s, params)[0])
        return told(keys, unit, fitness, state)

    return jax.jit(init), jax.jit(ask), jax.jit(tell)


def _in_box(box: Box, unit: np.ndarray) -> np.ndarray:
    """:meth:`Box.from_unit` on the host, rounded to the params' float32: the values
    reported are exactly the models evaluated."""
    values = box.lows + np.clip(np.asarray(unit, np.float64), 0.0, 1.0) * (box.highs - box.lows)
    return values.astype(np.float32).astype(np.float64)


@functools.cache
def _draws(batch: int, d: int) -> Callable[[jax.Array, int], jax.Array]:
    """``draw(keys, b)``: per key, ``batch`` points of ``[0, 1]^d``, each coordinate
    uniform or, with probability 1/2, snapped to its nearer end (jitted, cached).

    Half the mass on the box's faces and edges: the worst model of monotone physics often
    sits on them (a heavy cart, a weak push) in an interior band of another field, a
    region of a few parts in 10^4 of the box's volume that these draws land in a few
    times in 10^3. A point whose every coordinate would snap (a vertex: the grid's) stays
    uniform, so in 1-D every draw is uniform."""

    def one(key: jax.Array, b: int) -> jax.Array:
        uniform_key, snap_key = jax.random.split(jax.random.fold_in(key, b))
        unit = jax.random.uniform(uniform_key, (batch, d))
        snap = jax.random.bernoulli(snap_key, 0.5, (batch, d))
        snap &= ~snap.all(axis=1, keepdims=True)
        return jnp.where(snap, jnp.round(unit), unit)

    return jax.jit(jax.vmap(one, (0, None)))


@dataclasses.dataclass(frozen=True)
class SearchResult:
    """What :func:`search` found, per seed (the leading axis).

    Attributes:
      worst: ``(seeds, d)``, the best-scoring model's values.
      worst_score: ``(seeds,)``, its score.
      unit: ``(seeds, budget, d)``, every model scored, in unit coordinates, in order.
      scores: ``(seeds, budget)``, their scores.
      progress: per batch, ``(seeds, 2)``: evaluations so far, best score so far.
    """

    worst: np.ndarray
    worst_score: np.ndarray
    unit: np.ndarray
    scores: np.ndarray
    progress: list[np.ndarray]


def search(
    score: Callable[[np.ndarray], np.ndarray],
    box: Box,
    num_seeds: int,
    budget: int,
    key: jax.Array,
    *,
    population: int = POPULATION,
    starts: int = STARTS,
    explore: float = EXPLORE,
    first: np.ndarray | None = None,
    log: Callable[[str], None] | None = None,
) -> SearchResult:
    """Minimises ``score`` over the box for each seed, in exactly ``budget`` evaluations.

    Two phases, in batches of ``starts * population`` models (one compiled call each):

    1. *explore*: ``first`` (unit points, e.g. the comparison grid's), else the box's
       ``2^d`` vertices when they fit in the first batch, then random draws
       (:func:`_draws`, half their mass on the faces):
       ``explore * budget`` models rounded to whole batches, and at least ``first``;
    2. *refine*: ``starts`` CMA-ES instances side by side, each started at one of the
       best distinct points explored, with the steps :data:`STEPS` in turn, until
       the budget is spent (the last batch's leftover: the first members of one more draw).

    Args:
      score: ``(seeds, n, d)`` values -> ``(seeds, n)`` mean returns (``n`` = one batch).
      box: the set searched.
      num_seeds: seeds searched side by side (each its own search, its own keys).
      budget: models scored per seed (>= 1).
      key: the search's randomness (not the episodes').
      population: candidates per CMA-ES instance per generation (>= 2).
      starts: CMA-ES instances per seed (>= 1).
      explore: the fraction of the budget spent exploring (in ``[0, 1]``).
      first: ``(m, d)`` unit points every seed's search scores first.
      log: called with a progress line after each batch.
    """
    check_budget(budget)
    if population < 2 or starts < 1 or not 0 <= explore <= 1:
        raise ValueError(
            f"the search needs population >= 2, starts >= 1 and explore in [0, 1]; got "
            f"{population}, {starts} and {explore}"
        )
    d, batch = box.dims, starts * population
    seen_unit: list[np.ndarray] = []
    seen_scores: list[np.ndarray] = []
    progress: list[np.ndarray] = []

    def used() -> int:
        return sum(u.shape[1] for u in seen_unit)

    def evaluate(unit: np.ndarray, label: str) -> np.ndarray:
        """Scores ``(seeds, batch, d)`` unit points; counts and records the first ones
        the budget allows."""
        count = min(batch, budget - used())
        scores = np.asarray(score(_in_box(box, unit)), np.float64)
        seen_unit.append(np.clip(unit[:, :count], 0.0, 1.0))
        seen_scores.append(scores[:, :count])
        best = seen_scores[-1].min(axis=1)
        if progress:
            best = np.minimum(best, progress[-1][:, 1])
        progress.append(np.stack([np.full(num_seeds, used()), best], axis=1))
        if log:
            log(f"{label}: {used()}/{budget} evaluations, worst so far per seed "
                f"{np.round(best, 2).tolist()}")  # fmt: skip
        return scores

    explore_key, refine_key = jax.random.split(key)
    keys = jax.random.split(explore_key, num_seeds)
    cma_keys = jax.random.split(refine_key, num_seeds * starts)  # seed-major
    draw = _draws(batch, d)
    if first is None:
        first = np.array(list(itertools.product((0.0, 1.0), repeat=d)))
        first = first if len(first) <= batch else first[:0]
    explore_batches = max(1, round(explore * budget / batch)) if explore > 0 else 0
    explore_batches = max(explore_batches, -(-len(first) // batch))
    for b in range(explore_batches):
        if used() >= budget:
            break
        unit = np.array(draw(keys, b))
        part = first[b * batch : (b + 1) * batch]
        unit[:, : len(part)] = part
        evaluate(unit, f"explore {b + 1}/{explore_batches}")
    if used() < budget:
        init, ask, tell = _cma(d, population)
        if seen_unit:
            unit, scores = np.concatenate(seen_unit, axis=1), np.concatenate(seen_scores, axis=1)
        else:  # nothing explored: every instance starts at the centre
            unit, scores = np.full((num_seeds, 1, d), 0.5), np.zeros((num_seeds, 1))
        means = np.take_along_axis(
            unit, best_distinct(unit, scores, starts, STARTS_SPACING)[..., None], axis=1
        )
        steps = np.tile(np.resize(np.asarray(STEPS, np.float32), starts), num_seeds)
        state = init(cma_keys, jnp.asarray(means.reshape(-1, d), jnp.float32), steps)
        generation = 0
        while used() < budget:
            generation += 1
            gen_keys, unit, state = ask(cma_keys, generation, state)
            full = used() + batch <= budget
            scores = evaluate(
                np.asarray(unit).reshape(num_seeds, batch, d), f"generation {generation}"
            )
            if full:
                fitness = jnp.asarray(scores.reshape(-1, population), jnp.float32)
                state = tell(gen_keys, unit, fitness, state)
    unit, scores = np.concatenate(seen_unit, axis=1), np.concatenate(seen_scores, axis=1)
    rows, first = np.arange(num_seeds), np.argmin(scores, axis=1)
    return SearchResult(
        worst=_in_box(box, unit[rows, first]),
        worst_score=scores[rows, first],
        unit=unit,
        scores=scores,
        progress=progress,
    )


def best_distinct(unit: np.ndarray, scores: np.ndarray, count: int, spacing: float) -> np.ndarray:
    """``(seeds, count)`` indices: per seed, the ``count`` lowest-scoring points of
    ``unit`` (``(seeds, n, d)``), each at least ``spacing`` (max-norm) from the ones
    before it where possible; when too few are, the lowest-scoring of the rest fill the
    places (repeating when ``n < count``)."""
    out = np.empty((unit.shape[0], count), int)
    for s in range(unit.shape[0]):
        order = np.argsort(scores[s], kind="stable")
        chosen: list[int] = []
        for i in order:
            if all(np.max(np.abs(unit[s, i] - unit[s, c])) >= spacing for c in chosen):
                chosen.append(int(i))
            if len(chosen) == count:
                break
        rest = [int(i) for i in order if i not in chosen] or [int(i) for i in order]
        chosen += [rest[k % len(rest)] for k in range(count - len(chosen))]
        out[s] = chosen
    return out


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


def _fresh(returns: np.ndarray, seed: int) -> tuple[float, tuple[float, float]]:
    """Mean of one model's fresh returns and its 95% percentile-bootstrap interval."""
    return float(returns.mean()), stats.bootstrap_ci(returns, np.mean, seed=seed)


def _race(
    score: Callable[[str, np.ndarray, jax.Array, int], tuple[np.ndarray, np.ndarray]],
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
    ``score`` is :func:`stage_scorer`'s."""
    validation, counted = score("validation", candidates, keys.validation, validation_episodes)
    final = np.argsort(validation, axis=1, kind="stable")[:, : min(finalists, candidates.shape[1])]
    more, more_counted = score(
        "final", np.take_along_axis(candidates, final[..., None], 1), keys.final, final_episodes
    )
    counted = np.take_along_axis(counted, final, 1)
    pooled = np.take_along_axis(validation, final, 1) * counted + more * more_counted
    pooled = pooled / (counted + more_counted)
    rows_ = np.arange(candidates.shape[0])
    pick = np.argmin(pooled, axis=1)
    return final[rows_, pick], pooled[rows_, pick], final.shape[1]


def audit_run(
    built: Built,
    state: Any,
    task: str,
    box: Box,
    *,
    budget: int = DEFAULT_BUDGET,
    search_episodes: int = SEARCH_EPISODES,
    fresh_episodes: int = 100,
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
    log: Callable[[str], None] | None = None,
) -> TaskAudit:
    """Audits every seed of a saved run on ``task`` over ``box`` (see the module doc).

    Per seed: the search (``budget`` models on ``search_episodes`` episodes each), the
    ``shortlist`` best distinct models and the grid's worst re-scored on
    ``validation_episodes`` other episodes, the ``finalists`` worst there on
    ``final_episodes`` more, the worst of those (over both) re-evaluated on
    ``fresh_episodes`` fresh ones. Every model is scored on every episode of its stage,
    or, with ``tie_mass`` (e.g. :data:`TIE_MASS`), on half of them where its returns vary
    (:func:`stage_scorer`).
    The streams come from :func:`audit_keys`: the same ``seed`` gives the same audit.
    ``lanes``: episodes stepped side by side per seed (:data:`LANES`; ``None``: a
    stage's all at once), split over ``devices`` devices
    (default: :func:`default_devices`); another lane or device count runs the same
    episodes, laid out otherwise (see :func:`~robust_options.evaluate.evaluate_grid`).
    """
    check_budget(budget)
    if lanes is not None and (isinstance(lanes, bool) or not isinstance(lanes, int) or lanes < 1):
        raise ValueError(f"lanes must be an integer >= 1 or None, got {lanes!r}")
    devices = default_devices(lanes) if devices is None else devices
    check_devices(devices)
    counts = {"search_episodes": search_episodes, "fresh_episodes": fresh_episodes,
              "shortlist": shortlist, "validation_episodes": validation_episodes,
              "finalists": finalists, "final_episodes": final_episodes}  # fmt: skip
    for name, n in counts.items():
        if n < 1:
            raise ValueError(f"{name} must be >= 1, got {n}")
    if task not in built.trainer.tasks:
        raise ValueError(f"this run learned {list(built.trainer.tasks)}, not {task!r}")
    check_tie_mass(tie_mass)
    tic = time.perf_counter()
    num_seeds = jax.tree.leaves(state)[0].shape[0]
    keys = audit_keys(seed)
    returns = returns_fn(built, task, box, lanes, devices)
    stages: dict[str, StageCount] = {}
    score = stage_scorer(returns, state, return_floor(task, box), tie_mass, stages)

    n = grid_points(box, budget)
    grid = box.grid(n)
    grid_values = np.stack([grid.values[f] for f in box.fields], axis=1)
    # The search starts from the grid: a bad region the grid reaches is refined, not
    # missed, and the grid's scores are the search's first ones.
    grid_unit = (grid_values - box.lows) / (box.highs - box.lows)
    found = search(
        lambda values: score("search", values, keys.search, search_episodes)[0], box,
        num_seeds, budget, keys.search_noise, population=population, starts=starts,
        first=grid_unit, log=log,
    )  # fmt: skip
    grid_scores = found.scores[:, : len(grid_unit)]  # all of it unless 2^d > budget
    g = np.argmin(grid_scores, axis=1)
    if log:
        shown = np.round(grid_scores.min(axis=1), 2).tolist()
        log(f"grid of {n}^{box.dims}: worst per seed {shown}")
    # The grid's worst is validated beside the shortlist, so the model found is at least
    # as bad as it on the validation episodes, also where the search's noise ranked a
    # neighbour of it first and the shortlist's spacing left it out.
    listed = np.concatenate(
        [best_distinct(found.unit, found.scores, shortlist, SHORTLIST_SPACING), g[:, None]], axis=1
    )
    candidates = _in_box(box, np.take_along_axis(found.unit, listed[..., None], axis=1))
    grid_worst = candidates[:, -1]  # as scored (float32), like every candidate
    chosen, chosen_return, raced = _race(
        score, candidates, keys, finalists, validation_episodes, final_episodes
    )
    rows_ = np.arange(num_seeds)
    worst = candidates[rows_, chosen]
    if log:
        shown = np.round(chosen_return.astype(np.float64), 2).tolist()
        log(f"shortlist of {shortlist} and the grid's worst on {validation_episodes} validation "
            f"episodes, their worst {raced} on {final_episodes} more: worst per seed "
            f"{shown}")  # fmt: skip
        if tie_mass is not None:
            log("scored on every episode of their stage (tied), of all scored: " + ", ".join(
                f"{stage} {c.whole}/{c.models}" for stage, c in stages.items()))  # fmt: skip
    fresh = np.asarray(
        returns(state, jnp.asarray(np.stack([worst, grid_worst], axis=1)),
                jax.random.split(keys.fresh, fresh_episodes))
    )  # fmt: skip
    listed_search = found.scores[rows_, listed[rows_, chosen]]
    seeds = []
    for s in range(num_seeds):
        mean, ci = _fresh(fresh[s, 0], seed)
        grid_mean, grid_ci = _fresh(fresh[s, 1], seed)
        seeds.append(
            SeedAudit(
                seed=s,
                worst=dict(zip(box.fields, worst[s].tolist(), strict=True)),
                search_return=float(listed_search[s]),
                validation_return=float(chosen_return[s]),
                fresh_return=mean,
                fresh_ci=ci,
                grid_worst=dict(zip(box.fields, grid_worst[s].tolist(), strict=True)),
                grid_search_return=float(grid_scores[s, g[s]]),
                grid_fresh_return=grid_mean,
                grid_fresh_ci=grid_ci,
                evaluations=int(found.progress[-1][s, 0]),
                progress=np.stack([p[s] for p in found.progress]),
            )
        )
    return TaskAudit(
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
    )


def rows(agent: str, algo: str, audit: TaskAudit) -> list[dict[str, Any]]:
    """One CSV row per seed: the worst model found and its returns beside the grid's."""
    out = []
    for s in audit.seeds:
        out.append(
            {
                "agent": agent,
                "algo": algo,
                "task": audit.task,
                "seed": s.seed,
                **{f"worst_{f}": v for f, v in s.worst.items()},
                "search_return": s.search_return,
                "validation_return": s.validation_return,
                "fresh_return": s.fresh_return,
                "fresh_ci_low": s.fresh_ci[0],
                "fresh_ci_high": s.fresh_ci[1],
                **{f"grid_worst_{f}": v for f, v in s.grid_worst.items()},
                "grid_search_return": s.grid_search_return,
                "grid_fresh_return": s.grid_fresh_return,
                "grid_fresh_ci_low": s.grid_fresh_ci[0],
                "grid_fresh_ci_high": s.grid_fresh_ci[1],
                "evaluations": s.evaluations,
                "grid_models": audit.grid_points**audit.box.dims,
                "search_episodes": audit.search_episodes,
                "shortlist": audit.shortlist,
                "validation_episodes": audit.validation_episodes,
                "finalists": audit.finalists,
                "final_episodes": audit.final_episodes,
                "tie_mass": audit.tie_mass,
                "fresh_episodes": audit.fresh_episodes,
                "lanes": audit.lanes,
                "devices": audit.devices,
            }
        )
    return out


def to_json(agent: str, algo: str, audit: TaskAudit) -> dict[str, Any]:
    """Everything of one audit, JSON-ready: the box, the settings, per seed its row and
    its search's progress."""
    return {
        "agent": agent,
        "algo": algo,
        "task": audit.task,
        "box": audit.box.to_dict(),
        "budget": audit.budget,
        "grid_points": audit.grid_points,
        "search_episodes": audit.search_episodes,
        "fresh_episodes": audit.fresh_episodes,
        "shortlist": audit.shortlist,
        "validation_episodes": audit.validation_episodes,
        "finalists": audit.finalists,
        "final_episodes": audit.final_episodes,
        "tie_mass": audit.tie_mass,
        "stages": {stage: c._asdict() for stage, c in audit.stages.items()},
        "lanes": audit.lanes,
        "devices": audit.devices,
        "seed": audit.key_seed,
        "wall_s": audit.wall_s,
        "seeds": [
            {**row, "progress": s.progress.tolist()}
            for row, s in zip(rows(agent, algo, audit), audit.seeds, strict=True)
        ],
    }


def progress_figure(audits: Mapping[str, TaskAudit], return_range: tuple[float, float]) -> Any:
    """Best-so-far worst return (on the search's episodes) against evaluations, one line
    per agent and seed, each seed's grid worst a dotted line of its colour; the y axis
    spans the task's return range, the solved threshold dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2), layout="constrained")
    task = next(iter(audits.values())).task
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    line = 0
    for agent, audit in audits.items():
        for s in audit.seeds:
            colour = colours[line % len(colours)]
            line += 1
            ax.step(s.progress[:, 0], s.progress[:, 1], where="post", color=colour,
                    label=f"{agent} seed {s.seed}")  # fmt: skip
            ax.axhline(s.grid_search_return, color=colour, linestyle=":", linewidth=1)
    low, high = return_range
    data = np.concatenate([s.progress[:, 1] for a in audits.values() for s in a.seeds])
    ax.set_ylim(min(low, data.min()), max(high, data.max()))
    ax.axhline(envs.TASKS[task].solved, color="grey", linestyle="--", linewidth=1,
               label="solved")  # fmt: skip
    audit = next(iter(audits.values()))
    ax.set_xlabel("models evaluated (per seed)")
    scored = f"{audit.search_episodes}"
    if audit.tie_mass is not None and audit.search_episodes > 1:
        scored = f"{(audit.search_episodes + 1) // 2}, where tied {scored}"
    ax.set_ylabel(f"worst mean return so far ({scored} episodes)")
    ranges = ", ".join(f"{f} {lo:g}-{hi:g}" for f, (lo, hi) in audit.box.bounds.items())
    ax.set_title(
        textwrap.fill(f"{task}: worst-model search over {ranges}", 80)
        + f"\ndotted: the {audit.grid_points}^{audit.box.dims} grid's worst",
        fontsize=9,
    )
    ax.legend(fontsize=7, ncol=2)
    return fig


def write_progress_figure(
    path: str | os.PathLike, audits: Mapping[str, TaskAudit], return_range: tuple[float, float]
) -> None:
    import matplotlib.pyplot as plt

    fig = progress_figure(audits, return_range)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write(
    out: str | os.PathLike,
    audits: Mapping[str, Mapping[str, TaskAudit]],
    algos: Mapping[str, str],
) -> None:
    """Writes ``audit.csv`` (a row per agent, task and seed), ``audit.json`` (the same with
    each box and search progress) and ``audit_TASK.png`` per task into ``out``.

    Args:
      out: an existing directory.
      audits: task -> agent -> its audit.
      algos: agent -> the run's algorithm.
    """
    table = [
        row for task in audits.values() for agent, a in task.items()
        for row in rows(agent, algos[agent], a)
    ]  # fmt: skip
    fields = list(dict.fromkeys(k for row in table for k in row))
    with open(os.path.join(out, "audit.csv"), "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(table)
    with open(os.path.join(out, "audit.json"), "w") as f:
        everything = [
            to_json(agent, algos[agent], a) for task in audits.values() for agent, a in task.items()
        ]
        json.dump({"audits": everything}, f, indent=2)
    for task, by_agent in audits.items():
        steps = max(int(a.box.nominal.max_steps_in_episode) for a in by_agent.values())
        return_range = envs.TASKS[task].return_range(steps)
        write_progress_figure(os.path.join(out, f"audit_{task}.png"), by_agent, return_range)
