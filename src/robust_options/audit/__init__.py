"""Adversarial robustness audit: the worst fixed model of a box, searched, not gridded.

Robust-RL benchmarks state a policy's worst case as the minimum over a grid of a few
values per field, and between grid points the true worst case can hide. A model here is a
pure function of its params, so the audit searches a
:class:`~robust_options.envs.boxes.Box` for the model in which a saved policy does
worst (nature fixes the model for the whole episode):

    p* = argmin_{p in box} J(pi, p),   J(pi, p) = mean return of pi's episodes in model p.

Given a reference run (:class:`~robust_options.audit.scoring.Reference`), it searches for
the largest regret instead, ``argmax_p J(ref, p) - J(pi, p)`` with ``J(ref, p)`` the
reference's mean over its seeds on the same episodes: the same protocol, minimising the
per-episode difference of returns.

One concern per module, in the order the data flows:

- :mod:`~robust_options.audit.box_search`: the search in the box's unit cube (the comparison
  grid, random draws half on the faces, then CMA-ES), in exactly a budget of models;
- :mod:`~robust_options.audit.scoring`: every seed's returns in its own models on common
  episode keys (or minus a reference's), and a stage's mean scores (halved where returns
  vary, with ``tie_mass``);
- :mod:`~robust_options.audit.protocol`: :func:`audit_run`, the search's shortlist raced on
  fresh validation episodes, the model found re-evaluated on fresh ones, and the results;
- :mod:`~robust_options.audit.report`: the CSV rows, the JSON, ``audit.md`` (its table:
  :mod:`~robust_options.audit.table`), the progress figure and where the worst models lie.

The grid matters: the worst model of monotone physics (a longer pole, a heavier link) is
often a corner, which a clipped search reaches only by chance, and often it lies on a face
in the interior band of one field (a heavy cart and a weak push at a short pole), which
uniform draws seldom reach.
"""

from robust_options.audit.box_search import (
    EXPLORE,
    POPULATION,
    STARTS,
    STARTS_SPACING,
    STEPS,
    SearchResult,
    best_distinct,
    check_budget,
    search,
    unit_grid,
)
from robust_options.audit.protocol import (
    DEFAULT_BUDGET,
    FINAL_EPISODES,
    FINALISTS,
    FRESH_EPISODES,
    GRID_POINTS,
    SEARCH_EPISODES,
    SHORTLIST,
    SHORTLIST_SPACING,
    VALIDATION_EPISODES,
    AuditKeys,
    SeedAudit,
    TaskAudit,
    audit_keys,
    audit_run,
    grid_points,
)
from robust_options.audit.report import (
    SUMMARY_FILE,
    models_figure,
    progress_figure,
    rows,
    shown,
    summary,
    to_json,
    write,
    write_progress_figure,
)
from robust_options.audit.results import ReferenceRun, SeedRegret
from robust_options.audit.scoring import (
    LANES,
    QUEUE_DEPTH,
    TIE_MASS,
    Reference,
    StageCount,
    check_tie_mass,
    default_devices,
    queue_width,
    reference_returns_fn,
    regret_scores,
    return_floor,
    returns_fn,
    stage_scorer,
    tied,
)
from robust_options.audit.table import caption, found_table, markdown, regret_table

__all__ = [
    "DEFAULT_BUDGET",
    "EXPLORE",
    "FINALISTS",
    "FINAL_EPISODES",
    "FRESH_EPISODES",
    "GRID_POINTS",
    "LANES",
    "POPULATION",
    "QUEUE_DEPTH",
    "SEARCH_EPISODES",
    "SHORTLIST",
    "SHORTLIST_SPACING",
    "STARTS",
    "STARTS_SPACING",
    "STEPS",
    "SUMMARY_FILE",
    "TIE_MASS",
    "VALIDATION_EPISODES",
    "AuditKeys",
    "Reference",
    "ReferenceRun",
    "SearchResult",
    "SeedAudit",
    "SeedRegret",
    "StageCount",
    "TaskAudit",
    "audit_keys",
    "audit_run",
    "best_distinct",
    "caption",
    "check_budget",
    "check_tie_mass",
    "default_devices",
    "found_table",
    "grid_points",
    "markdown",
    "models_figure",
    "progress_figure",
    "queue_width",
    "reference_returns_fn",
    "regret_scores",
    "regret_table",
    "return_floor",
    "returns_fn",
    "rows",
    "search",
    "shown",
    "stage_scorer",
    "summary",
    "tied",
    "to_json",
    "unit_grid",
    "write",
    "write_progress_figure",
]
