"""The worst-model search: explored points, then CMA-ES, in a box's unit cube.

:func:`search` minimises a score over ``[0, 1]^d`` in exactly a given budget of
evaluations, in batches of one compiled call each. First it explores: given points (the
comparison grid's, :func:`unit_grid`), then random draws with half their mass on the
cube's faces (:func:`_draws`). Then it refines with CMA-ES (Hansen 2016, "The CMA
Evolution Strategy: A Tutorial"; evosax's ``CMA_ES``), several instances per seed, each
started at one of the best distinct points explored (:func:`best_distinct`), each
candidate clipped into the cube (the Euclidean projection onto the box) before it is
scored and told.

Exploring first matters because returns over a box are multimodal at the level of their
noise, and CMA-ES refines around the points it starts from: a bad region that no explored
point falls in stays unvisited. So the instances alternate two initial steps
(:data:`STEPS`): a local refinement of the best start, and a wider search around the next.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from robust_options.envs.boxes import Box, face_biased_units

POPULATION = 8  # candidates per CMA-ES instance and generation: CMA-ES's 4 + 3 ln d in 4-D
STARTS = 4  # CMA-ES instances per seed, from different explored points
# The budget's fraction spent exploring (the given points, then random draws). Returns
# over a box are multimodal at the level of their noise, with small bad regions that
# CMA-ES finds only from an explored point near them: exploring less misses some.
EXPLORE = 0.5
# The CMA-ES instances' initial steps in the unit cube, in turn over the starts (best
# first): a local refinement of the best explored point, a wider search around the next,
# the two regimes of BIPOP-CMA-ES (Hansen 2009) side by side instead of in restarts.
STEPS = (0.1, 0.3)
STARTS_SPACING = 0.1  # unit-cube max-norm between CMA-ES starting points


def check_budget(budget: int) -> None:
    """A budget is a number of model evaluations per seed, at least 1."""
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise ValueError(f"the audit's budget must be an integer >= 1, got {budget!r}")


def unit_grid(dims: int, points_per_axis: int) -> np.ndarray:
    """``(points_per_axis ** dims, dims)``: the product grid of the unit cube, ends
    included, the first coordinate varying slowest (the order of :meth:`Box.grid`)."""
    axis = np.linspace(0.0, 1.0, points_per_axis)
    return np.array(list(itertools.product(axis, repeat=dims)))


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


@functools.cache
def _draws(batch: int, d: int) -> Callable[[jax.Array, int], jax.Array]:
    """``draw(keys, b)``: per key, ``batch`` points of ``[0, 1]^d`` from
    :func:`~robust_options.envs.boxes.face_biased_units` of ``fold_in(key, b)`` (half
    their mass on the faces; jitted, cached)."""
    one = lambda key, b: face_biased_units(jax.random.fold_in(key, b), batch, d)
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


@dataclasses.dataclass
class _Scored:
    """A search's history: it scores batches of unit points (the models' values rounded
    as :meth:`Box.values_at_unit` rounds them), and keeps the first ones the budget
    allows, in order, with the best score so far after each batch."""

    score: Callable[[np.ndarray], np.ndarray]
    box: Box
    budget: int
    log: Callable[[str], None] | None
    unit: list[np.ndarray] = dataclasses.field(default_factory=list)
    scores: list[np.ndarray] = dataclasses.field(default_factory=list)
    progress: list[np.ndarray] = dataclasses.field(default_factory=list)

    @property
    def used(self) -> int:
        """Models scored and counted so far, per seed."""
        return sum(u.shape[1] for u in self.unit)

    def __call__(self, unit: np.ndarray, label: str) -> np.ndarray:
        """Scores ``(seeds, batch, d)`` unit points: every score, of which the first ones
        the budget allows are recorded."""
        count = min(unit.shape[1], self.budget - self.used)
        scores = np.asarray(self.score(self.box.values_at_unit(unit)), np.float64)
        self.unit.append(np.clip(unit[:, :count], 0.0, 1.0))
        self.scores.append(scores[:, :count])
        best = self.scores[-1].min(axis=1)
        if self.progress:
            best = np.minimum(best, self.progress[-1][:, 1])
        self.progress.append(np.stack([np.full(len(best), self.used), best], axis=1))
        if self.log:
            self.log(
                f"{label}: {self.used}/{self.budget} evaluations, worst so far per seed "
                f"{np.round(best, 2).tolist()}"
            )
        return scores

    def history(self) -> tuple[np.ndarray, np.ndarray]:
        """``(seeds, used, d)`` unit points and ``(seeds, used)`` scores, in order."""
        return np.concatenate(self.unit, axis=1), np.concatenate(self.scores, axis=1)


def _explore(
    scored: _Scored, keys: jax.Array, first: np.ndarray, batch: int, explore: float
) -> None:
    """The exploration: batches of random draws (one key per seed), ``first`` in their
    first places; ``explore`` of the budget, rounded to whole batches, and at least the
    batches that ``first`` fills."""
    draw = _draws(batch, scored.box.dims)
    batches = max(1, round(explore * scored.budget / batch)) if explore > 0 else 0
    batches = max(batches, -(-len(first) // batch))
    for b in range(batches):
        if scored.used >= scored.budget:
            break
        unit = np.array(draw(keys, b))
        part = first[b * batch : (b + 1) * batch]
        unit[:, : len(part)] = part
        scored(unit, f"explore {b + 1}/{batches}")


def _refine(scored: _Scored, keys: jax.Array, num_seeds: int, population: int) -> None:
    """CMA-ES until the budget is spent: one instance per key (``num_seeds`` x starts,
    seed-major), each started at one of its seed's best distinct points scored so far
    (the cube's centre where none were), with the steps :data:`STEPS` in turn. A last
    batch that the budget cuts short is scored but not told."""
    d, starts = scored.box.dims, len(keys) // num_seeds
    batch = starts * population
    init, ask, tell = _cma(d, population)
    if scored.unit:
        unit, scores = scored.history()
    else:  # nothing explored: every instance starts at the centre
        unit, scores = np.full((num_seeds, 1, d), 0.5), np.zeros((num_seeds, 1))
    means = np.take_along_axis(
        unit, best_distinct(unit, scores, starts, STARTS_SPACING)[..., None], axis=1
    )
    steps = np.tile(np.resize(np.asarray(STEPS, np.float32), starts), num_seeds)
    state = init(keys, jnp.asarray(means.reshape(-1, d), jnp.float32), steps)
    generation = 0
    while scored.used < scored.budget:
        generation += 1
        gen_keys, unit, state = ask(keys, generation, state)
        full = scored.used + batch <= scored.budget
        scores = scored(np.asarray(unit).reshape(num_seeds, batch, d), f"generation {generation}")
        if full:
            fitness = jnp.asarray(scores.reshape(-1, population), jnp.float32)
            state = tell(gen_keys, unit, fitness, state)


def _check_search(population: int, starts: int, explore: float) -> None:
    """A search needs a population of 2 or more, a start, and a fraction to explore."""
    if population < 2 or starts < 1 or not 0 <= explore <= 1:
        raise ValueError(
            f"the search needs population >= 2, starts >= 1 and explore in [0, 1]; got "
            f"{population}, {starts} and {explore}"
        )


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
    _check_search(population, starts, explore)
    batch = starts * population
    if first is None:
        first = unit_grid(box.dims, 2)
        first = first if len(first) <= batch else first[:0]
    explore_key, refine_key = jax.random.split(key)
    scored = _Scored(score, box, budget, log)
    _explore(scored, jax.random.split(explore_key, num_seeds), first, batch, explore)
    if scored.used < budget:
        _refine(scored, jax.random.split(refine_key, num_seeds * starts), num_seeds, population)
    unit, scores = scored.history()
    rows, best = np.arange(num_seeds), np.argmin(scores, axis=1)
    return SearchResult(
        worst=box.values_at_unit(unit[rows, best]),
        worst_score=scores[rows, best],
        unit=unit,
        scores=scores,
        progress=scored.progress,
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
