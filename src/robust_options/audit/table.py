"""The audit's answer as a table: per seed, the model found, its fresh return and interval.

:func:`found_table` is the last thing :func:`~robust_options.audit.protocol.audit_run` logs
and what ``audit.md`` holds (:func:`~robust_options.audit.report.write`): the columns of
``audit.csv`` that answer the audit, with units, one row per seed, the grid's worst beside
(in an audit by regret, the regret: :func:`regret_table`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from robust_options import envs

if TYPE_CHECKING:
    from robust_options.audit.results import TaskAudit


def coordinate(value: float) -> str:
    """A model's coordinate as the table shows it: 4 significant digits."""
    return f"{value:.4g}"


def mean_return(value: float) -> str:
    """A mean return as the table shows it: one decimal."""
    return f"{value:.1f}"


def interval(ci: tuple[float, float]) -> str:
    """A 95% interval as the table shows it: ``"low to high"``, one decimal each."""
    return f"{mean_return(ci[0])} to {mean_return(ci[1])}"


def found_table(audit: TaskAudit) -> list[list[str]]:
    """A header and one row per seed: the seed, the model found (a column per field of the
    box, with its unit), its mean return on the fresh episodes and their 95% interval, and
    the same two for the comparison grid's worst model (:func:`caption` says so); in an
    audit by regret, :func:`regret_table`."""
    from robust_options.plots import field_label  # matplotlib, only when a table is made

    if audit.reference is not None:
        return regret_table(audit)
    spec = envs.TASKS[audit.task]
    header = [
        "seed",
        *(field_label(spec, f) for f in audit.box.fields),
        "fresh return",
        "95% interval",
        "grid's worst",
        "its interval",
    ]
    rows = [
        [
            str(s.seed),
            *(coordinate(s.worst[f]) for f in audit.box.fields),
            mean_return(s.fresh_return),
            interval(s.fresh_ci),
            mean_return(s.grid_fresh_return),
            interval(s.grid_fresh_ci),
        ]
        for s in audit.seeds
    ]
    return [header, *rows]


def regret_table(audit: TaskAudit) -> list[list[str]]:
    """:func:`found_table` of an audit by regret: per seed the model of largest regret
    found, the seed's and the reference's mean returns on the same fresh episodes, the
    regret (the reference's minus the seed's) and its 95% interval, and the same regret
    for the comparison grid's model of largest regret."""
    from robust_options.plots import field_label  # matplotlib, only when a table is made

    spec = envs.TASKS[audit.task]
    header = [
        "seed",
        *(field_label(spec, f) for f in audit.box.fields),
        "fresh return",
        "reference's",
        "regret",
        "95% interval",
        "grid's regret",
        "its interval",
    ]
    rows = [
        [
            str(s.seed),
            *(coordinate(s.worst[f]) for f in audit.box.fields),
            mean_return(s.fresh_return),
            mean_return(s.regret.reference_fresh_return),
            mean_return(s.regret.fresh_regret),
            interval(s.regret.fresh_regret_ci),
            mean_return(s.regret.grid_fresh_regret),
            interval(s.regret.grid_fresh_regret_ci),
        ]
        for s in audit.seeds
    ]
    return [header, *rows]


def reference_name(audit: TaskAudit) -> str:
    """An audit by regret's reference as the outputs name it: ``"RUN (ALGO, N seeds)"``."""
    ref = audit.reference
    return f"{ref.run} ({ref.algo}, {ref.seeds} seed{'' if ref.seeds == 1 else 's'})"


def caption(audit: TaskAudit) -> str:
    """What :func:`found_table`'s returns are, in one line."""
    if audit.reference is not None:
        return (
            f"by regret against {reference_name(audit)}: fresh return, the "
            f"seed's mean over {audit.fresh_episodes} fresh episodes at the model of largest "
            "regret found; reference's, the reference's mean over its seeds on the same "
            "episodes; regret, the reference's minus the seed's, with the 95% interval of "
            "the paired per-episode difference; grid's regret, that of the "
            f"{audit.grid_points}^{audit.box.dims} grid's model of largest regret, on the "
            "same episodes"
        )
    return (
        f"fresh return: the mean over {audit.fresh_episodes} fresh episodes, with its 95% "
        f"interval; grid's worst: the worst model of the {audit.grid_points}^{audit.box.dims} "
        "grid, on the same episodes"
    )


def markdown(table: Sequence[Sequence[str]]) -> str:
    """``table`` (a header, then rows) as a Markdown table, its columns padded to one
    width, so that it reads the same printed and rendered."""
    widths = [max(len(row[i]) for row in table) for i in range(len(table[0]))]
    pad = lambda cells: [c.ljust(w) for c, w in zip(cells, widths, strict=True)]
    line = lambda cells: "| " + " | ".join(pad(cells)) + " |"
    rule = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(table[0]), rule, *(line(row) for row in table[1:])])
