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
import itertools
import math
from typing import Literal

from robust_options import envs
from robust_options.config import (
    field,
    hyperparams_class,
    hyperparams_of,
    is_int,
    is_real,
    require,
    require_positive_int,
    require_positive_real,
    traced_fields,
)
from robust_options.envs import specs
from robust_options.envs.sets import UncertaintySet
from robust_options.qlearning.switches import ALGORITHMS, BOX_TARGETS, GENERAL_DEFAULTS, Switches


@dataclasses.dataclass(frozen=True)
class DQNConfig:
    """Hyperparameters of a run; validated on construction (errors name the field).

    Step counts are env steps per task, summed over the task's ``num_envs`` parallel
    environments (the tasks step in lockstep; one scan step is ``num_envs`` env steps per
    task); ``batch_size`` is the total over tasks per update.
    """

    algo: str = field("rodqn", "the agent: " + ", ".join(ALGORITHMS))
    plugins: tuple[str, ...] = field(
        (),
        "modules (names or .py paths) that register tasks defined outside the package "
        "(robust_options.envs.register), imported before the config is built; saved "
        "with the run, so its sweeps find them",
    )
    tasks: tuple[str, ...] = field(("CartPole", "Acrobot"), "tasks learnt in one network")
    total_episodes: int | None = field(
        None, "episodes over all tasks, split equally (the paper: 3000); none: no cap"
    )
    max_steps: int = field(150_000, "cap on env steps per task: the length of a run")
    chunk_steps: int = field(
        15_000,
        "env steps per task between checkpoints; where it does not divide max_steps, the "
        "longest chunk below it that does (a multiple of num_envs, at least a quarter of it)",
    )
    num_models: int = field(5, "sampled models in each task's set (the paper: 5), plus nominal")
    uncertainty_seed: int = field(0, "seed of the sampled uncertainty sets")
    uncertainty_kind: Literal["sampled", "even"] | None = field(
        None,
        "'sampled': num_models draws from the paper's distribution; 'even': num_models "
        "evenly spaced values over the paper's range (both with the nominal model first); "
        "none: the algorithm's ('even' for dr-worst and static-robust-worst, else 'sampled')",
    )
    uncertainty: tuple[str, ...] = field(
        (),
        "a task's own set, replacing its uncertainty_kind set: " + specs.GRAMMAR + " (a box, "
        "a continuous set, trains rodqn, static-robust*, universal and the agents acting "
        "in its models, dr*, oracle: uniform draws from the box, worst and fixed models at "
        "its held points; a FILE.json is copied into the config)",
    )
    box_samples: int = field(4, "a box's seeded points held beside its vertices and centre")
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
    num_envs: int = field(1, "parallel environments per task, stepped together")
    hidden_size: int = field(128, "width of the three hidden layers")
    dueling: bool = field(False, "dueling output layers: Q = V + A - mean(A)")
    double_dqn: bool = field(False, "bootstrap Q_target(s', argmax_a' Q_online(s', a'))")
    learning_rate: float = field(2.5e-4, "Adam's step size", traced=True)
    anneal_lr: bool = field(True, "decay the learning rate linearly to 0 over max_steps")
    adam_eps: float = field(1e-8, "Adam's epsilon", traced=True)
    max_grad_norm: float = field(10.0, "global-norm gradient clipping threshold", traced=True)
    gamma: float = field(0.99, "discount", traced=True)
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
    cvar_alpha: float = field(
        0.5, "rodqn-cvar: the mean of the worst ceil(alpha K) of K backups", traced=True
    )
    contamination: float = field(
        0.5, "rodqn-eps: (1 - eps) nominal backup + eps worst backup", traced=True
    )
    worst_model_rate: float = field(
        0.5,
        "dr-worst: fraction of episodes acted in the model with the lowest recent return "
        "(the others in a uniformly drawn one)",
        traced=True,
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
    return_window: int = field(20, "episodes averaged in the episode_return metric")

    def __post_init__(self) -> None:
        _fill_algorithm_defaults(self)
        _check_choices(self)
        _check_tasks(self)
        _check_uncertainty(self)
        _check_numbers(self)
        _check_adversary(self)
        _check_layout(self)

    @property
    def switches(self) -> Switches:
        """What ``algo`` switches on (heads, target, the models acted in)."""
        return ALGORITHMS[self.algo]

    @property
    def chunk_length(self) -> int:
        """Env steps per task in each chunk (:func:`dividing_chunk`): ``chunk_steps`` where
        it divides ``max_steps``."""
        return dividing_chunk(self.max_steps, self.chunk_steps, self.num_envs)

    @property
    def num_chunks(self) -> int:
        """Chunks in a run (``max_steps / chunk_length``; a checkpoint after each)."""
        return self.max_steps // self.chunk_length

    @property
    def scan_steps(self) -> int:
        """Scan steps in a chunk: each steps every task's ``num_envs`` environments once."""
        return self.chunk_length // self.num_envs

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

    def hyperparams(self) -> Hyperparams:
        """The traced fields (:data:`TRACED`) as float32 scalars."""
        return hyperparams_of(self)


TRACED: tuple[str, ...] = traced_fields(DQNConfig)
# The traced fields as the run takes them (float32 arrays), generated from TRACED.
Hyperparams = hyperparams_class(DQNConfig)
# A chunk chosen to divide max_steps is at least 1 / SHORTEST_CHUNK of chunk_steps: a run
# has at most that many times the chunks (and checkpoints) asked for.
SHORTEST_CHUNK = 4


def chunk_notes(c: DQNConfig) -> tuple[str, ...]:
    """What a driver tells the user before training: the chunk chosen where ``chunk_steps``
    does not divide ``max_steps`` (:func:`dividing_chunk`)."""
    if c.chunk_length == c.chunk_steps:
        return ()
    n = c.num_chunks
    chunks = f"{n} chunks" if n > 1 else "one chunk"
    return (
        f"max_steps {c.max_steps} is not a multiple of chunk_steps {c.chunk_steps}: "
        f"{chunks} of {c.chunk_length} env steps per task instead (the longest that divides it)",
    )


def _divisors(n: int) -> list[int]:
    """Every divisor of ``n >= 1``."""
    small = [d for d in range(1, math.isqrt(n) + 1) if n % d == 0]
    return small + [n // d for d in small]


def dividing_chunk(max_steps: int, chunk_steps: int, num_envs: int) -> int:
    """The env steps per task of each chunk of a run: ``chunk_steps`` where it divides
    ``max_steps``, else the longest multiple of ``num_envs`` below it that does (``max_steps``
    where ``chunk_steps`` exceeds it). Both counts are multiples of ``num_envs``.

    Every chunk then has one length, so one compiled chunk runs them all (a shorter last
    chunk would compile a second), and a resume, from the same config, finds the same
    chunks; a run whose ``chunk_steps`` divides keeps its chunks.
    """
    most, whole = chunk_steps // num_envs, max_steps // num_envs  # in scan steps
    if whole % most == 0 or whole <= most:
        return min(chunk_steps, max_steps)
    return max(d for d in _divisors(whole) if d <= most) * num_envs


def _chunk_fits(max_steps: int, chunk_steps: int, num_envs: int) -> bool:
    """:func:`dividing_chunk` is at least ``1 / SHORTEST_CHUNK`` of ``chunk_steps`` (or
    the whole run)."""
    shortest = min(chunk_steps, max_steps) / SHORTEST_CHUNK
    return dividing_chunk(max_steps, chunk_steps, num_envs) >= shortest


def _nearest_fits(max_steps: int, chunk_steps: int, num_envs: int) -> tuple[int, int]:
    """The nearest ``max_steps`` below and above the given one whose chunks fit
    (:func:`_chunk_fits`); the multiples of ``chunk_steps`` around it fit, so the search
    ends by them."""
    fits = lambda n: _chunk_fits(n, chunk_steps, num_envs)
    below = next(n for n in range(max_steps, 0, -num_envs) if fits(n))
    above = next(n for n in itertools.count(max_steps, num_envs) if fits(n))
    return below, above


def _fill_algorithm_defaults(c: DQNConfig) -> None:
    """A known ``algo``, and its values of the fields left ``None`` (saved as such)."""
    require(c.algo in ALGORITHMS, "algo", c.algo, f"one of {sorted(ALGORITHMS)}")
    chosen = dict(GENERAL_DEFAULTS) | dict(ALGORITHMS[c.algo].defaults)
    for name, value in chosen.items():
        if getattr(c, name) is None:
            object.__setattr__(c, name, value)


def _check_choices(c: DQNConfig) -> None:
    """The fields that take one of a few values, or a bool."""
    for name, kinds in (("schedule", ("lockstep", "alternate")),
                        ("uncertainty_kind", specs.KINDS)):  # fmt: skip
        value = getattr(c, name)
        require(value in kinds, name, value, f"one of {list(kinds)}")
    flags = ("dueling", "double_dqn", "anneal_lr", "nominal_reward_termination")
    for name in (*flags, "bounded_targets"):
        value = getattr(c, name)
        require(isinstance(value, bool), name, value, "a bool")
    plugins = c.plugins
    require(
        isinstance(plugins, tuple) and all(isinstance(p, str) for p in plugins),
        "plugins",
        plugins,
        "a tuple of module names or .py file paths",
    )


def _check_tasks(c: DQNConfig) -> None:
    """Registered tasks with discrete actions, each once; an episode budget the tasks split
    equally."""
    tasks = c.tasks
    require(isinstance(tasks, tuple) and len(tasks) > 0, "tasks", tasks, "a non-empty tuple")
    for task in tasks:
        require(task in envs.REGISTRY, "tasks", task, f"one of {sorted(envs.REGISTRY)}")
        discrete = f"a task with discrete actions ({task}'s are continuous; DQN picks an index)"
        require(not envs.REGISTRY[task].continuous, "tasks", task, discrete)
    require(len(set(tasks)) == len(tasks), "tasks", tasks, "free of duplicates")
    n, total = len(tasks), c.total_episodes
    if total is not None:
        require(
            is_int(total) and total >= n,
            "total_episodes",
            total,
            f"None or an integer >= the number of tasks ({n})",
        )
        require(total % n == 0, "total_episodes", total, f"divisible by the number of tasks ({n})")


def _check_uncertainty(c: DQNConfig) -> None:
    """Each ``uncertainty`` spec is inline (no file left to read), builds a valid set, and
    names a task of the run once; a box only for the targets that train on one and the
    agents that act in its models."""
    given = c.uncertainty
    require(isinstance(given, tuple), "uncertainty", given, "a tuple of set specs")
    require(all(isinstance(s, str) for s in given), "uncertainty", given, "strings")
    seen = []
    for spec in given:
        task, _, is_box = specs.config_spec(spec)
        require(task in c.tasks, "uncertainty", spec, f"a set of one of {c.tasks}")
        require(task not in seen, "uncertainty", spec, f"the only set given for {task}")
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
        seen.append(task)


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
    require_positive_int(c, "max_steps", "chunk_steps", "num_models", "hidden_size")
    require_positive_int(c, "buffer_size", "learning_starts", "train_every")
    require_positive_int(c, "target_update_every", "num_envs", "updates_per_step")
    require_positive_int(c, "exploration_steps", "return_window", "batch_size", "box_steps")
    require_positive_int(c, "adversary_candidates", "adversary_episodes")
    samples, index = c.box_samples, c.acting_model
    require(is_int(samples) and samples >= 0, "box_samples", samples, "an integer >= 0")
    require(is_int(index) and index >= 0, "acting_model", index, "an integer >= 0")
    require_positive_real(c, "learning_rate", "adam_eps", "max_grad_norm", "huber_delta")
    unit = ("gamma", "contamination", "worst_model_rate", "epsilon_start", "epsilon_end")
    for name in unit:
        value = getattr(c, name)
        require(is_real(value) and 0 <= value <= 1, name, value, "in [0, 1]")
    for name in ("target_tau", "cvar_alpha"):
        value = getattr(c, name)
        require(is_real(value) and 0 < value <= 1, name, value, "in (0, 1]")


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
    if not _chunk_fits(c.max_steps, c.chunk_steps, c.num_envs):
        below, above = _nearest_fits(c.max_steps, c.chunk_steps, c.num_envs)
        raise ValueError(
            f"max_steps must be a multiple of a chunk of chunk_steps / {SHORTEST_CHUNK} to "
            f"chunk_steps ({c.chunk_steps}) env steps that is a multiple of num_envs "
            f"({c.num_envs}), as {below} and {above} are, got {c.max_steps!r}"
        )
    require(
        c.num_envs <= min(c.buffer_size, c.return_window),
        "num_envs",
        c.num_envs,
        f"at most buffer_size ({c.buffer_size}) and return_window ({c.return_window}): one "
        "step's transitions and finished episodes go to distinct rows",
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
