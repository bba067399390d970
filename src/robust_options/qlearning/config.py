"""The deep agents' config: every hyperparameter of a run, validated on construction.

Hyperparameters come in two kinds (rejax's split), declared once per field with
:func:`robust_options.config.field`. *Static* fields set array shapes, loop lengths or
code paths and are baked into the compiled run. *Traced* ones (:data:`TRACED`) reach it
as float32 arrays in a :data:`Hyperparams`, generated from them.

Construction has no side effects: it imports no plugin and reads no file
(:func:`robust_options.config.prepare_overrides` does both where the CLI builds a config).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import ClassVar, Literal

from robust_options import envs
from robust_options.agent_config import AgentConfig
from robust_options.config import (
    field,
    hyperparams_class,
    is_int,
    is_real,
    require,
    require_positive_int,
    require_positive_real,
    traced_fields,
)
from robust_options.envs import specs
from robust_options.qlearning.switches import BOX_TARGETS, GENERAL_DEFAULTS, Q_ALGORITHMS, QSwitches


@dataclasses.dataclass(frozen=True)
class DQNConfig(AgentConfig):
    """Hyperparameters of a run; validated on construction (errors name the field).

    The shared fields are :class:`~robust_options.agent_config.AgentConfig`'s. Step counts
    are env steps per task, summed over the task's ``num_envs`` parallel environments (the
    tasks step in lockstep; one scan step is ``num_envs`` env steps per task);
    ``batch_size`` is the total over tasks per update.
    """

    ALGORITHMS: ClassVar[Mapping[str, QSwitches]] = Q_ALGORITHMS

    algo: str = field("rodqn", "the agent: " + ", ".join(Q_ALGORITHMS))
    total_episodes: int | None = field(
        None, "episodes over all tasks, split equally (the paper: 3000); none: no cap"
    )
    box_steps: int = field(16, "projected-gradient steps of the robust min over a box")
    nominal_reward_termination: bool = field(
        False, "robust target with the observed reward and termination, not each model's"
    )
    bounded_targets: bool | None = field(
        None,
        "clip TD targets to the task's possible values, 0 to reward_per_step/(1-gamma); "
        "none: the algorithm's (on for dr-worst and static-robust-worst, else off)",
    )
    schedule: Literal["lockstep", "alternate"] = field(
        "lockstep",
        "'lockstep': every task acts and learns at every step; 'alternate': the paper's "
        "alternating episodes, one task at a time acting and training its own head (step "
        "counts then count the acting task's steps: each task gets about half of them)",
    )
    dueling: bool = field(False, "dueling output layers: Q = V + A - mean(A)")
    double_dqn: bool = field(False, "bootstrap Q_target(s', argmax_a' Q_online(s', a'))")
    huber_delta: float = field(
        10.0, "Huber loss threshold: quadratic for |TD error| below it", traced=True
    )
    buffer_size: int = field(50_000, "transitions stored per task")
    batch_size: int = field(64, "transitions per update, split equally between tasks")
    learning_starts: int = field(1_000, "env steps before the first update")
    train_every: int = field(1, "env steps between updates")
    updates_per_step: int = field(1, "gradient updates each time an update is due")
    target_update_every: int = field(1, "env steps between target-network updates")
    target_tau: float = field(
        0.005, "target-network rate: < 1 Polyak averaging, 1 a copy", traced=True
    )
    adversary_found: int = field(
        0,
        "worst nature over a box: models an in-training search adds to a growing set before "
        "each chunk, which the worst share acts in (IWOCS); 0: the worst held point instead",
    )
    adversary_candidates: int = field(32, "models the in-training search scores per task")
    adversary_episodes: int = field(8, "greedy episodes each candidate is scored on")
    acting_model: int = field(
        0, "oracle: index of the set's model every episode acts in (0: nominal)", traced=True
    )
    epsilon_start: float = field(1.0, "exploration rate at the start", traced=True)
    epsilon_end: float = field(0.05, "exploration rate after the decay", traced=True)
    exploration_steps: int = field(20_000, "env steps of the linear epsilon decay", traced=True)

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_choices(self)
        _check_tasks(self)
        _check_box(self)
        _check_numbers(self)
        _check_adversary(self)
        _check_layout(self)

    def algorithm_defaults(self) -> dict[str, object]:
        """``uncertainty_kind`` and ``bounded_targets``: the algorithm's, else the general ones."""
        return dict(GENERAL_DEFAULTS) | dict(Q_ALGORITHMS[self.algo].defaults)

    @property
    def scan_steps(self) -> int:
        """Scan steps in a chunk: each steps every task's ``num_envs`` environments once."""
        return self.chunk_length // self.num_envs

    @property
    def total_scan_steps(self) -> int:
        """Scan steps in the run: ``max_steps`` env steps per task (a longer last chunk's
        steps past them are masked)."""
        return self.max_steps // self.num_envs


TRACED: tuple[str, ...] = traced_fields(DQNConfig)
# The traced fields as the run takes them (float32 arrays), generated from TRACED.
Hyperparams = hyperparams_class(DQNConfig)


def _check_choices(c: DQNConfig) -> None:
    """The fields that take one of a few values, or a bool."""
    choices = ("lockstep", "alternate")
    require(c.schedule in choices, "schedule", c.schedule, f"one of {list(choices)}")
    flags = ("dueling", "double_dqn", "nominal_reward_termination", "bounded_targets")
    for name in flags:
        value = getattr(c, name)
        require(isinstance(value, bool), name, value, "a bool")


def _check_tasks(c: DQNConfig) -> None:
    """Tasks with discrete actions; an episode budget the tasks split equally."""
    for task in c.tasks:
        discrete = f"a task with discrete actions ({task}'s are continuous; DQN picks an index)"
        require(not envs.REGISTRY[task].continuous, "tasks", task, discrete)
    n, total = len(c.tasks), c.total_episodes
    if total is not None:
        require(
            is_int(total) and total >= n,
            "total_episodes",
            total,
            f"None or an integer >= the number of tasks ({n})",
        )
        require(total % n == 0, "total_episodes", total, f"divisible by the number of tasks ({n})")


def _check_box(c: DQNConfig) -> None:
    """A box only for the targets that train on one and the agents that act in its models."""
    for spec in c.uncertainty:
        task, _, is_box = specs.config_spec(spec)
        if is_box:
            target, acts = c.switches.target, c.switches.randomised
            require(
                target in BOX_TARGETS or (target == "nominal" and acts),
                "uncertainty",
                spec,
                f"a finite set: a box trains the targets {list(BOX_TARGETS)} or acts in its "
                f"models (dr, dr-worst, oracle), and {c.algo}'s target is {target!r}; give "
                f"{c.algo} a grid over the box instead (e.g. '{task}:FIELD=LOW:HIGH:5'), or "
                "train the box with an algo that takes one (rodqn, static-robust*, universal, dr*)",
            )


def _check_adversary(c: DQNConfig) -> None:
    """An in-training adversary searches a box that the worst nature draws from."""
    found = c.adversary_found
    require(is_int(found) and found >= 0, "adversary_found", found, "an integer >= 0")
    if found == 0:
        return
    require(
        found <= c.adversary_candidates,
        "adversary_found",
        found,
        f"at most adversary_candidates ({c.adversary_candidates})",
    )
    boxed = any(specs.config_spec(spec)[2] for spec in c.uncertainty)
    require(
        c.switches.nature == "worst" and boxed,
        "adversary_found",
        found,
        f"0 for {c.algo} without a box: the adversary searches a box that the worst nature "
        "draws from (dr-worst, static-robust-worst with --uncertainty TASK:field=lo~hi)",
    )


def _check_numbers(c: DQNConfig) -> None:
    """Counts are positive integers; rates and probabilities lie in their ranges."""
    require_positive_int(c, "buffer_size", "learning_starts", "train_every")
    require_positive_int(c, "target_update_every", "updates_per_step")
    require_positive_int(c, "exploration_steps", "batch_size", "box_steps")
    require_positive_int(c, "adversary_candidates", "adversary_episodes")
    index = c.acting_model
    require(is_int(index) and index >= 0, "acting_model", index, "an integer >= 0")
    require_positive_real(c, "huber_delta")
    for name in ("epsilon_start", "epsilon_end"):
        value = getattr(c, name)
        require(is_real(value) and 0 <= value <= 1, name, value, "in [0, 1]")
    tau = c.target_tau
    require(is_real(tau) and 0 < tau <= 1, "target_tau", tau, "in (0, 1]")


def _check_layout(c: DQNConfig) -> None:
    """Chunks, parallel environments and batches fit together."""
    n = len(c.tasks)
    for name in ("chunk_steps", "max_steps"):
        require(
            getattr(c, name) % c.num_envs == 0,
            name,
            getattr(c, name),
            f"a multiple of num_envs ({c.num_envs}): a scan step is num_envs env steps",
        )
    require(
        c.num_envs <= c.buffer_size,
        "num_envs",
        c.num_envs,
        f"at most buffer_size ({c.buffer_size}): one step's transitions go to distinct rows",
    )
    if c.schedule == "alternate":
        require(
            c.num_envs == 1,
            "num_envs",
            c.num_envs,
            "1 with schedule='alternate' (tasks take turns one episode at a time)",
        )
    require(c.batch_size % n == 0, "batch_size", c.batch_size, f"divisible by {n}")
    require(
        c.batch_size // n <= c.buffer_size,
        "batch_size",
        c.batch_size,
        f"at most num_tasks * buffer_size ({n * c.buffer_size}): a task's share of "
        "the batch must fit in its buffer",
    )
