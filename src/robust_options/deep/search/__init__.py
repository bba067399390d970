"""Vectorised hyperparameter search of the deep DQN and actor-critic (deep ROPI) agents,
ranked by a robust objective.

Split along its layers: :mod:`~.families` (what the search needs of a family: a
:class:`Learner` of the base config; the searchable algorithms), :mod:`~.space` (the
searched fields and their candidates), :mod:`~.members` (one config x seed trained and
evaluated; vmapped, sharded over devices), :mod:`~.ranking` (the robust objective and the
ranked table) and :mod:`~.driver` (chunks of one compiled call, resume, outputs).
``hparam_search.py`` is its command line.
"""

from robust_options.deep.search.driver import (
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
from robust_options.deep.search.families import (
    ALGO_FAMILY,
    LEARNERS,
    Learner,
    actor_critic_learner,
    deep_learner,
    learner,
)
from robust_options.deep.search.members import (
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
from robust_options.deep.search.ranking import (
    markdown,
    return_range,
    summarise,
    task_summary,
    train_args,
)
from robust_options.deep.search.space import (
    Dimension,
    candidates,
    check_field,
    configs_of,
    load_space,
    parse_dimension,
    parse_space,
)

__all__ = [
    "ALGO_FAMILY",
    "AXIS",
    "BEST_ARGS",
    "BEST_JSON",
    "LEARNERS",
    "RESULTS_CSV",
    "RESULTS_MD",
    "Dimension",
    "Evaluation",
    "Learner",
    "Search",
    "actor_critic_learner",
    "candidates",
    "check_field",
    "configs_of",
    "deep_learner",
    "learner",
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
