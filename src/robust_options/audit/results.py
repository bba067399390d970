"""What an audit reports: one seed's audit and one task's (:mod:`~robust_options.audit.protocol`
runs it, :mod:`~robust_options.audit.table` and :mod:`~robust_options.audit.report` show it)."""

from __future__ import annotations

import dataclasses

import numpy as np

from robust_options.audit.scoring import StageCount
from robust_options.envs.boxes import Box


@dataclasses.dataclass(frozen=True)
class SeedRegret:
    """An audit by regret's answer for one seed, on the fresh episodes of its
    :class:`SeedAudit` (the agent's fresh returns are there).

    Attributes:
      reference_fresh_return: the reference run's mean return (over its seeds and the
        fresh episodes) at the model found.
      fresh_regret, fresh_regret_ci: the reference's fresh mean minus the seed's, and a
        95% percentile-bootstrap interval of the paired per-episode difference.
      grid_reference_fresh_return, grid_fresh_regret, grid_fresh_regret_ci: the same for
        the comparison grid's model of largest regret (on the search's episodes).
    """

    reference_fresh_return: float
    fresh_regret: float
    fresh_regret_ci: tuple[float, float]
    grid_reference_fresh_return: float
    grid_fresh_regret: float
    grid_fresh_regret_ci: tuple[float, float]


@dataclasses.dataclass(frozen=True)
class ReferenceRun:
    """The run an audit by regret measured against, as reported: its directory, its
    algorithm and its number of seeds."""

    run: str
    algo: str
    seeds: int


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
      searched: ``(evaluations, d)``, every model the search scored, in the box's fields
        and units, in order.
      searched_returns: ``(evaluations,)``, their mean returns on the search's episodes.
      regret: an audit by regret's answer (:class:`SeedRegret`); ``None`` otherwise.

    In an audit by regret (:attr:`TaskAudit.reference`), ``worst`` and ``grid_worst`` are
    the models of largest regret, and the scores of the search and validation
    (``search_return``, ``validation_return``, ``grid_search_return``, ``progress``'s
    second column, ``searched_returns``) are means of the seed's return minus the
    reference's: minus the regret. ``fresh_return`` and ``grid_fresh_return`` stay the
    seed's own returns.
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
    searched: np.ndarray
    searched_returns: np.ndarray
    regret: SeedRegret | None = None


@dataclasses.dataclass(frozen=True)
class TaskAudit:
    """Every seed of one run audited on one task's box: its seeds' audits, the protocol
    (``tie_mass``: see :func:`~robust_options.audit.scoring.stage_scorer`) and what each
    stage scored (``stages``: ``"search"``, ``"validation"``, ``"final"``); ``reference``:
    the run an audit by regret measured against (``None``: an audit of returns)."""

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
    reference: ReferenceRun | None = None
