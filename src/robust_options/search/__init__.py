"""Vectorised hyperparameter search of any registered algorithm, ranked by a robust objective.

Split along its layers: :mod:`~.space` (the searched fields, a config's traced ones, and
their candidates), :mod:`~.members` (one config x seed trained and evaluated through the
:class:`~robust_options.algorithm.Algorithm` contract; vmapped, sharded over devices),
:mod:`~.ranking` (the robust objective and the ranked table) and :mod:`~.driver` (chunks
of one compiled call, resume, outputs). ``hparam_search.py`` is its command line.
"""

from robust_options.search.driver import (
    BEST_ARGS,
    BEST_JSON,
    RESULTS_CSV,
    RESULTS_MD,
    Search,
    load_chunks,
    run_search,
    save_chunk,
    write_outputs,
)
from robust_options.search.members import (
    AXIS,
    Evaluation,
    member_fn,
    padded,
    run_members,
    settings_of,
    shard,
    to_host,
    vectorised,
)
from robust_options.search.ranking import (
    markdown,
    return_range,
    summarise,
    task_summary,
    train_args,
)
from robust_options.search.space import (
    Dimension,
    candidates,
    check_field,
    configs_of,
    load_space,
    parse_dimension,
    parse_space,
)

__all__ = [
    "AXIS",
    "BEST_ARGS",
    "BEST_JSON",
    "RESULTS_CSV",
    "RESULTS_MD",
    "Dimension",
    "Evaluation",
    "Search",
    "candidates",
    "check_field",
    "configs_of",
    "load_chunks",
    "load_space",
    "markdown",
    "member_fn",
    "padded",
    "parse_dimension",
    "parse_space",
    "return_range",
    "run_members",
    "run_search",
    "save_chunk",
    "settings_of",
    "shard",
    "summarise",
    "task_summary",
    "to_host",
    "train_args",
    "vectorised",
    "write_outputs",
]
