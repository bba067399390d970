"""Audits of saved runs over boxes of models (``eval_sweep.py --attack``): every seed of
every run searched for its worst model in each box it learned the task of, or, against a
reference run, for its model of largest regret (:func:`robust_options.audit.audit_run`).

:func:`prepare` restores the runs and the reference run and checks every box around each
run's own nominal model before any search runs; :func:`audit_runs` audits; :func:`write`
puts the results into a directory (:func:`robust_options.audit.write`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

from robust_options import audit
from robust_options.envs.boxes import Box
from robust_options.envs.specs import attack_box
from robust_options.saved_runs import Restored, restore_reference_run, restore_runs

# The audit's counted settings (audit_run's keywords) and their defaults.
COUNTS = {
    "budget": audit.DEFAULT_BUDGET,
    "search_episodes": audit.SEARCH_EPISODES,
    "validation_episodes": audit.VALIDATION_EPISODES,
    "final_episodes": audit.FINAL_EPISODES,
    "lanes": audit.LANES,
}


@dataclasses.dataclass(frozen=True)
class Plan:
    """What an audit runs on, every input read and checked before any search runs.

    Attributes:
      restored: agent -> its run, restored.
      jobs: ``(agent, task, box)`` per run and box of a task it learned, the box's nominal
        model the run's own.
      reference: the run regret is measured against, or ``None`` (the worst return).
    """

    restored: dict[str, Restored]
    jobs: list[tuple[str, str, Box]]
    reference: audit.Reference | None


def audit_reference(
    run: str | None, restored: dict[str, Restored], specs: Sequence[tuple[str, Box]]
) -> audit.Reference | None:
    """The reference ``run`` an audit measures regret against (``None`` without one),
    checked to have learned every task of the ``specs`` boxes that a run learned."""
    reference = restore_reference_run(run, restored, specs)
    if reference is None:
        return None
    algorithm, state, record = reference
    return audit.Reference(algorithm, state, run, record["algo"])


def prepare(
    runs: Sequence[str],
    boxes: Sequence[str],
    *,
    plugins: Sequence[str] = (),
    reference_run: str | None = None,
) -> Plan:
    """The :class:`Plan` of an audit of ``runs`` on the ``boxes`` specs
    (``TASK:field=lo~hi,...``, read after the ``plugins`` and the runs' own, which may
    register their tasks), against the ``reference_run`` if given; raises ``ValueError`` or
    ``FileNotFoundError``."""
    restored = restore_runs(runs, plugins)
    specs = [attack_box(spec) for spec in boxes]
    reference = audit_reference(reference_run, restored, specs)
    jobs = [
        (agent, task, dataclasses.replace(b, nominal=algorithm.sets[task].nominal))
        for agent, (algorithm, _, _) in restored.items()
        for task, b in specs
        if task in algorithm.tasks
    ]
    return Plan(restored, jobs, reference)


def audit_runs(
    plan: Plan,
    *,
    episodes: int,
    halve: bool = False,
    devices: int | None = None,
    seed: int = 0,
    log: Callable[[str], None] | None = None,
    **counts: int,
) -> dict[str, dict[str, audit.TaskAudit]]:
    """``task -> agent -> audit`` of every job of ``plan``: its found models' returns on
    ``episodes`` fresh episodes; ``halve``: each model on half of a stage's episodes where
    its returns vary (:data:`robust_options.audit.TIE_MASS`); ``devices`` split the lanes;
    ``counts``: any of :data:`COUNTS` (default theirs). Each search's progress is logged
    as ``AGENT on TASK: LINE``."""
    unknown = set(counts) - set(COUNTS)
    if unknown:
        raise TypeError(f"audit_runs got unknown counts {sorted(unknown)}")
    counts = {**COUNTS, **counts}
    results: dict[str, dict[str, audit.TaskAudit]] = {}
    for agent, task, b in plan.jobs:
        algorithm, state, _ = plan.restored[agent]
        at = f"{agent} on {task}"
        results.setdefault(task, {})[agent] = audit.audit_run(
            algorithm,
            state,
            task,
            b,
            fresh_episodes=episodes,
            devices=devices,
            tie_mass=audit.TIE_MASS if halve else None,
            seed=seed,
            reference=plan.reference,
            log=None if log is None else lambda line, at=at: log(f"{at}: {line}"),
            **counts,
        )
    return results


def write(out: str, plan: Plan, results: dict[str, dict[str, audit.TaskAudit]]) -> None:
    """Writes the audit's files into the directory ``out`` (:func:`robust_options.audit.write`)."""
    algos = {agent: record["algo"] for agent, (_, _, record) in plan.restored.items()}
    audit.write(out, results, algos)
