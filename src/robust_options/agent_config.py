"""The fields every deep agent's config shares, declared once, and their one validator.

:class:`AgentConfig` holds what the Q-learners (``DQNConfig``) and the actor-critic
(``ACConfig``) both read: the algorithm, the tasks learnt in one network, the run's length
and chunks, the uncertainty sets, the shared optimiser and robust-target fields, and the
return window. A family subclasses it, sets its algorithms (:attr:`AgentConfig.ALGORITHMS`)
and, where its default differs, redeclares a field with :func:`~robust_options.config.
override` (the meaning stays the base's).

``chunk_steps`` means the same in every family: env steps per task between checkpoints;
the last chunk may be shorter (:attr:`AgentConfig.num_chunks`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any, ClassVar, Literal

from robust_options import envs
from robust_options.config import (
    field,
    hyperparams_of,
    is_int,
    is_real,
    require,
    require_positive_int,
    require_positive_real,
)
from robust_options.envs import specs
from robust_options.envs.sets import UncertaintySet


@dataclasses.dataclass(frozen=True)
class AgentConfig:
    """Fields every deep agent shares; validated on construction (errors name the field).

    Step counts are env steps per task, summed over the task's ``num_envs`` environments.
    A subclass sets :attr:`ALGORITHMS` (``algo`` -> its switches) and may give, per
    algorithm, the values of the fields left ``None`` (:meth:`algorithm_defaults`).
    """

    ALGORITHMS: ClassVar[Mapping[str, Any]] = {}

    algo: str = field("", "the agent")
    plugins: tuple[str, ...] = field(
        (),
        "modules (names or .py paths) that register tasks defined outside the package "
        "(robust_options.envs.register), imported before the config is built; saved "
        "with the run, so its sweeps find them",
    )
    tasks: tuple[str, ...] = field(("CartPole", "Acrobot"), "tasks learnt in one network")
    max_steps: int = field(150_000, "env steps per task: the length of a run")
    chunk_steps: int = field(
        15_000, "env steps per task between checkpoints (the last chunk may be shorter)"
    )
    num_models: int = field(5, "sampled models in each task's set (the paper: 5), plus nominal")
    uncertainty_seed: int = field(0, "seed of the sampled uncertainty sets")
    uncertainty_kind: Literal["sampled", "even"] | None = field(
        None,
        "'sampled': num_models draws from the paper's distribution; 'even': num_models "
        "evenly spaced values over the paper's range (both with the nominal model first); "
        "none: the algorithm's",
    )
    uncertainty: tuple[str, ...] = field(
        (),
        "a task's own set, replacing its uncertainty_kind set: " + specs.GRAMMAR + " (a box, "
        "a continuous set, is held as its vertices, centre and box_samples seeded points; a "
        "FILE.json is copied into the config)",
    )
    box_samples: int = field(4, "a box's seeded points held beside its vertices and centre")
    num_envs: int = field(1, "parallel environments per task, stepped together")
    hidden_size: int = field(128, "width of the hidden layers")
    learning_rate: float = field(2.5e-4, "Adam's step size", traced=True)
    anneal_lr: bool = field(True, "decay the learning rate linearly to 0 over the run")
    adam_eps: float = field(1e-8, "Adam's epsilon", traced=True)
    max_grad_norm: float = field(10.0, "global-norm gradient clipping threshold", traced=True)
    gamma: float = field(0.99, "discount", traced=True)
    cvar_alpha: float = field(
        0.5, "the CVaR targets: the mean of the worst ceil(alpha K) of K backups", traced=True
    )
    contamination: float = field(
        0.5, "the contamination targets: (1 - eps) nominal backup + eps worst", traced=True
    )
    worst_model_rate: float = field(
        0.5,
        "the worst natures: share of episodes acted in the model of lowest recent return "
        "(the others in a uniformly drawn one)",
        traced=True,
    )
    return_window: int = field(20, "episodes averaged in the episode_return metric")

    def __post_init__(self) -> None:
        algos = type(self).ALGORITHMS
        require(self.algo in algos, "algo", self.algo, f"one of {sorted(algos)}")
        for name, value in self.algorithm_defaults().items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        _check_plugins(self)
        _check_tasks(self)
        _check_uncertainty(self)
        _check_numbers(self)

    def algorithm_defaults(self) -> dict[str, Any]:
        """The values of the fields left ``None``, for this config's ``algo``."""
        return {"uncertainty_kind": "sampled"}

    @property
    def switches(self) -> Any:
        """What ``algo`` switches on."""
        return type(self).ALGORITHMS[self.algo]

    @property
    def chunk_length(self) -> int:
        """Env steps per task in each chunk but maybe the last: ``chunk_steps``, at most
        the run."""
        return min(self.chunk_steps, self.max_steps)

    @property
    def num_chunks(self) -> int:
        """Chunks in a run, a checkpoint after each; the last may be shorter."""
        return math.ceil(self.max_steps / self.chunk_length)

    def notes(self) -> tuple[str, ...]:
        """What the driver prints before training: a shorter last chunk."""
        last = self.max_steps - (self.num_chunks - 1) * self.chunk_length
        if last == self.chunk_length:
            return ()
        return (
            f"{self.num_chunks} chunks of {self.chunk_length} env steps per task, the last "
            f"of {last} (max_steps {self.max_steps} is not a multiple of chunk_steps)",
        )

    def hyperparams(self) -> Any:
        """The traced fields as float32 scalars, as the run takes them."""
        return hyperparams_of(self)

    def uncertainty_sets(self) -> tuple[UncertaintySet, ...]:
        """Each task's uncertainty set: its ``uncertainty`` spec if given (a box as its
        held points, :func:`~robust_options.envs.boxes.held_points`), else by
        ``uncertainty_kind`` (the paper's samples, or evenly spaced)."""
        return specs.sets_for(
            self.tasks,
            self.uncertainty,
            self.uncertainty_kind,
            self.num_models,
            self.uncertainty_seed,
            self.box_samples,
        )


def _check_plugins(c: AgentConfig) -> None:
    plugins = c.plugins
    require(
        isinstance(plugins, tuple) and all(isinstance(p, str) for p in plugins),
        "plugins",
        plugins,
        "a tuple of module names or .py file paths",
    )


def _check_tasks(c: AgentConfig) -> None:
    """Registered tasks, each once."""
    tasks = c.tasks
    require(isinstance(tasks, tuple) and len(tasks) > 0, "tasks", tasks, "a non-empty tuple")
    for task in tasks:
        require(task in envs.REGISTRY, "tasks", task, f"one of {sorted(envs.REGISTRY)}")
    require(len(set(tasks)) == len(tasks), "tasks", tasks, "free of duplicates")


def _check_uncertainty(c: AgentConfig) -> None:
    """Each ``uncertainty`` spec is inline (no file left to read), builds a valid set, and
    names a task of the run once."""
    given = c.uncertainty
    require(isinstance(given, tuple), "uncertainty", given, "a tuple of set specs")
    require(all(isinstance(s, str) for s in given), "uncertainty", given, "strings")
    seen = []
    for spec in given:
        task, _, _ = specs.config_spec(spec)
        require(task in c.tasks, "uncertainty", spec, f"a set of one of {c.tasks}")
        require(task not in seen, "uncertainty", spec, f"the only set given for {task}")
        seen.append(task)
    kind = c.uncertainty_kind
    require(kind in specs.KINDS, "uncertainty_kind", kind, f"one of {list(specs.KINDS)}")


def _check_numbers(c: AgentConfig) -> None:
    """Counts are positive integers; rates and probabilities lie in their ranges."""
    require_positive_int(c, "max_steps", "chunk_steps", "num_models", "num_envs")
    require_positive_int(c, "hidden_size", "return_window")
    samples = c.box_samples
    require(is_int(samples) and samples >= 0, "box_samples", samples, "an integer >= 0")
    require(isinstance(c.anneal_lr, bool), "anneal_lr", c.anneal_lr, "a bool")
    require_positive_real(c, "learning_rate", "adam_eps", "max_grad_norm")
    for name in ("gamma", "contamination", "worst_model_rate"):
        value = getattr(c, name)
        require(is_real(value) and 0 <= value <= 1, name, value, "in [0, 1]")
    require(
        is_real(c.cvar_alpha) and 0 < c.cvar_alpha <= 1, "cvar_alpha", c.cvar_alpha, "in (0, 1]"
    )
