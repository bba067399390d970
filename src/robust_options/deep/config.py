"""The deep agents' config: which algorithm, and every hyperparameter, validated.

Hyperparameters come in two kinds (rejax's split), declared once per field with
:func:`robust_options.config.field`. *Static* fields set array shapes, loop lengths or
code paths and are baked into the compiled run. *Traced* ones (:data:`TRACED`) reach it
as float32 arrays in a :class:`Hyperparams`, carried in the runner state, so
``jax.vmap(agent.train)(keys, hyperparams)`` runs many configs x seeds in one compiled
call, and a checkpoint holds its own hyperparameters.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from robust_options import envs, robust
from robust_options.config import (
    field,
    is_int,
    is_real,
    require,
    require_positive_int,
    require_positive_real,
    traced_fields,
)
from robust_options.envs.uncertainty import (
    Box,
    UncertaintySet,
    box,
    box_from_spec,
    even_set,
    from_spec,
    inline_spec,
    paper_set,
)

TARGETS = ("nominal", "min", "mean", "cvar", "contamination", "double", "per-model")
NATURES = ("nominal", "uniform", "worst", "fixed", "per-step")
# The targets a box set trains: the min searches it, the per-model target draws from it.
BOX_TARGETS = ("min", "per-model")


@dataclasses.dataclass(frozen=True)
class Switches:
    """What distinguishes the algorithms.

    Attributes:
      option_heads: one head per task (Option-DQN) instead of one shared head (DQN).
      target: how the TD target treats the uncertainty set (:data:`TARGETS`):
        ``"nominal"`` the stored transition; ``"min"`` (robust), ``"mean"`` (soft-robust),
        ``"cvar"``, ``"contamination"`` and ``"double"`` reduce the backups of every model
        (:mod:`robust_options.robust`); ``"per-model"`` backs each transition up in one
        model drawn from the set, with no reduction (the episode-static agent).
      nature: which model of the uncertainty set the agent acts in (:data:`NATURES`):
        ``"nominal"`` the nominal model, as the paper's agents do; ``"uniform"`` one drawn
        uniformly at every reset (domain randomisation); ``"worst"`` at every reset, with
        probability ``worst_model_rate`` the model with the lowest recent episode return,
        else a uniform draw (an episode-static adversary, after EPOpt, Rajeswaran et al.
        2017); ``"fixed"`` model ``acting_model`` in every episode (the per-setting
        oracle); ``"per-step"`` at every step the model minimising the agent's own backup
        (the robust min's choice, in the loop: an (s,a)-rectangular adversary).
      model_input: the Q-network also takes the model's normalised params ``omega`` and
        acts greedily on ``min_omega Q(s, a, omega)`` over the set (episode-static).
      defaults: config fields this algorithm sets when they are not given (``None``).
    """

    option_heads: bool
    target: str
    nature: str = "nominal"
    model_input: bool = False
    defaults: tuple[tuple[str, object], ...] = ()

    def __post_init__(self) -> None:
        require(self.target in TARGETS, "target", self.target, f"one of {list(TARGETS)}")
        require(self.nature in NATURES, "nature", self.nature, f"one of {list(NATURES)}")

    @property
    def randomised(self) -> bool:
        """Whether episodes act in models of the set other than the nominal."""
        return self.nature in ("uniform", "worst", "fixed")


ALGORITHMS: dict[str, Switches] = {
    "dqn": Switches(option_heads=False, target="nominal"),
    "odqn": Switches(option_heads=True, target="nominal"),
    "rodqn": Switches(option_heads=True, target="min"),
    "soft-robust": Switches(option_heads=True, target="mean"),
    "dr": Switches(option_heads=True, target="nominal", nature="uniform"),
    "dr-worst": Switches(
        option_heads=True,
        target="nominal",
        nature="worst",
        defaults=(("uncertainty_kind", "even"), ("bounded_targets", True)),
    ),
    "oracle": Switches(option_heads=True, target="nominal", nature="fixed"),
    "rodqn-cvar": Switches(option_heads=True, target="cvar"),
    "rodqn-eps": Switches(option_heads=True, target="contamination"),
    "rodqn-double": Switches(option_heads=True, target="double"),
    "static-robust": Switches(option_heads=True, target="per-model", model_input=True),
    "odqn-adversary": Switches(option_heads=True, target="nominal", nature="per-step"),
    "static-robust-dr": Switches(
        option_heads=True, target="per-model", nature="uniform", model_input=True
    ),
    "static-robust-worst": Switches(
        option_heads=True,
        target="per-model",
        nature="worst",
        model_input=True,
        defaults=(("uncertainty_kind", "even"), ("bounded_targets", True)),
    ),
}


# The values of the fields that default to the algorithm's, for algorithms that set none.
GENERAL_DEFAULTS = (("uncertainty_kind", "sampled"), ("bounded_targets", False))


@dataclasses.dataclass(frozen=True)
class DQNConfig:
    """Hyperparameters of a run; validated on construction (errors name the field).

    Step counts are env steps per task, summed over the task's ``num_envs`` parallel
    environments (the tasks step in lockstep; one scan step is ``num_envs`` env steps per
    task); ``batch_size`` is the total over tasks per update. BENCHMARKS.md and
    REPRODUCTION.md record how the defaults were chosen.
    """

    algo: str = field("rodqn", "the agent: " + ", ".join(ALGORITHMS))
    plugins: tuple[str, ...] = field(
        (),
        "modules imported first, each registering tasks defined outside the package "
        "(robust_options.envs.register); saved with the run, so its sweeps find them",
    )
    tasks: tuple[str, ...] = field(("CartPole", "Acrobot"), "tasks learnt in one network")
    total_episodes: int | None = field(
        None, "episodes over all tasks, split equally (the paper: 3000); none: no cap"
    )
    max_steps: int = field(150_000, "cap on env steps per task: the length of a run")
    chunk_steps: int = field(15_000, "env steps per task between checkpoints")
    num_models: int = field(5, "sampled models in each task's set (the paper: 5), plus nominal")
    uncertainty_seed: int = field(0, "seed of the sampled uncertainty sets")
    uncertainty_kind: str | None = field(
        None,
        "'sampled': num_models draws from the paper's distribution; 'even': num_models "
        "evenly spaced values over the paper's range (both with the nominal model first); "
        "none: the algorithm's ('even' for dr-worst and static-robust-worst, else 'sampled')",
    )
    uncertainty: tuple[str, ...] = field(
        (),
        "a task's own set, 'Task:field=v1/v2/...' or 'Task:field=lo:hi:n' (several fields: "
        "their product; the nominal model added first if missing), or 'Task=FILE.json' (a "
        "saved set, e.g. a run's uncertainty/Task.json, copied into the config); replaces "
        "that task's uncertainty_kind set. 'Task:field=lo~hi[,field=lo~hi]' is a box, a "
        "continuous set (targets min and per-model: rodqn, static-robust*)",
    )
    box_samples: int = field(
        4,
        "a box's seeded uniform points, beside its vertices and centre: the points the "
        "agent acts on and the robust min's search starts from",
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
    schedule: str = field(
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
    acting_model: int = field(
        0, "oracle: index of the set's model every episode acts in (0: nominal)", traced=True
    )
    epsilon_start: float = field(1.0, "exploration rate at the start", traced=True)
    epsilon_end: float = field(0.05, "exploration rate after the decay", traced=True)
    exploration_steps: int = field(20_000, "env steps of the linear epsilon decay", traced=True)
    return_window: int = field(20, "episodes averaged in the episode_return metric")

    def __post_init__(self) -> None:
        require(self.algo in ALGORITHMS, "algo", self.algo, f"one of {sorted(ALGORITHMS)}")
        self._resolve_algorithm_defaults()
        schedules = ("lockstep", "alternate")
        schedule = self.schedule
        require(schedule in schedules, "schedule", schedule, f"one of {list(schedules)}")
        kinds = ("sampled", "even")
        kind = self.uncertainty_kind
        require(kind in kinds, "uncertainty_kind", kind, f"one of {list(kinds)}")
        self._import_plugins()
        self._check_tasks()
        self._check_uncertainty()
        require_positive_int(
            self, "max_steps", "chunk_steps", "num_models", "hidden_size", "buffer_size"
        )
        require_positive_int(self, "learning_starts", "train_every", "target_update_every")
        require_positive_int(self, "num_envs", "updates_per_step")
        require_positive_int(self, "exploration_steps", "return_window", "batch_size")
        require_positive_int(self, "box_steps")
        samples = self.box_samples
        require(is_int(samples) and samples >= 0, "box_samples", samples, "an integer >= 0")
        flags = ("dueling", "double_dqn", "anneal_lr", "nominal_reward_termination")
        for name in (*flags, "bounded_targets"):
            value = getattr(self, name)
            require(isinstance(value, bool), name, value, "a bool")
        self._check_layout()
        require_positive_real(self, "learning_rate", "adam_eps", "max_grad_norm", "huber_delta")
        require(is_real(self.gamma) and 0 <= self.gamma <= 1, "gamma", self.gamma, "in [0, 1]")
        tau = self.target_tau
        require(is_real(tau) and 0 < tau <= 1, "target_tau", tau, "in (0, 1]")
        alpha = self.cvar_alpha
        require(is_real(alpha) and 0 < alpha <= 1, "cvar_alpha", alpha, "in (0, 1]")
        eps = self.contamination
        require(is_real(eps) and 0 <= eps <= 1, "contamination", eps, "in [0, 1]")
        rate = self.worst_model_rate
        require(is_real(rate) and 0 <= rate <= 1, "worst_model_rate", rate, "in [0, 1]")
        index = self.acting_model
        require(is_int(index) and index >= 0, "acting_model", index, "an integer >= 0")
        for name in ("epsilon_start", "epsilon_end"):
            value = getattr(self, name)
            require(is_real(value) and 0 <= value <= 1, name, value, "in [0, 1]")

    def _resolve_algorithm_defaults(self) -> None:
        """Fields left ``None`` take the algorithm's value (:attr:`Switches.defaults`), else
        the library's; the config then holds (and saves) the values it runs with."""
        chosen = dict(GENERAL_DEFAULTS) | dict(ALGORITHMS[self.algo].defaults)
        for name, value in chosen.items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)

    def _import_plugins(self) -> None:
        plugins = self.plugins
        require(isinstance(plugins, tuple), "plugins", plugins, "a tuple of module names")
        for module in plugins:
            try:
                importlib.import_module(module)
            except ImportError as err:
                raise ValueError(f"plugins: cannot import {module!r}: {err}") from None

    def _check_tasks(self) -> None:
        tasks = self.tasks
        require(isinstance(tasks, tuple) and len(tasks) > 0, "tasks", tasks, "a non-empty tuple")
        for task in tasks:
            require(task in envs.REGISTRY, "tasks", task, f"one of {sorted(envs.REGISTRY)}")
        require(len(set(tasks)) == len(tasks), "tasks", tasks, "free of duplicates")
        n, total = len(tasks), self.total_episodes
        if total is not None:
            require(
                is_int(total) and total >= n,
                "total_episodes",
                total,
                f"None or an integer >= the number of tasks ({n})",
            )
            require(
                total % n == 0, "total_episodes", total, f"divisible by the number of tasks ({n})"
            )

    def _check_uncertainty(self) -> None:
        """Each ``uncertainty`` spec parses, builds a valid set, and names a task of the run
        once."""
        specs = self.uncertainty
        require(isinstance(specs, tuple), "uncertainty", specs, "a tuple of set specs")
        require(all(isinstance(s, str) for s in specs), "uncertainty", specs, "strings")
        specs = tuple(inline_spec(spec) for spec in specs)
        object.__setattr__(self, "uncertainty", specs)  # a set file is read once, here
        seen = []
        for spec in specs:
            try:
                task, made = set_from_spec(spec)
            except (TypeError, ValueError) as err:
                raise ValueError(f"uncertainty {spec!r} is not a valid set: {err}") from None
            require(task in self.tasks, "uncertainty", spec, f"a set of one of {self.tasks}")
            require(task not in seen, "uncertainty", spec, f"the only set given for {task}")
            if isinstance(made, Box) or box_of(made) is not None:
                target = self.switches.target
                require(
                    target in BOX_TARGETS,
                    "uncertainty",
                    spec,
                    f"a finite set: a box trains the targets {list(BOX_TARGETS)}, and "
                    f"{self.algo}'s target is {target!r}",
                )
            seen.append(task)

    def _check_layout(self) -> None:
        """Chunks, parallel environments and batches fit together."""
        n = len(self.tasks)
        require(
            self.max_steps % self.chunk_steps == 0,
            "max_steps",
            self.max_steps,
            f"a multiple of chunk_steps ({self.chunk_steps})",
        )
        require(
            self.chunk_steps % self.num_envs == 0,
            "chunk_steps",
            self.chunk_steps,
            f"a multiple of num_envs ({self.num_envs}): a scan step is num_envs env steps",
        )
        require(
            self.num_envs <= min(self.buffer_size, self.return_window),
            "num_envs",
            self.num_envs,
            f"at most buffer_size ({self.buffer_size}) and return_window "
            f"({self.return_window}): one step's transitions and finished episodes go to "
            "distinct rows",
        )
        if self.schedule == "alternate":
            require(
                self.num_envs == 1,
                "num_envs",
                self.num_envs,
                "1 with schedule='alternate' (tasks take turns one episode at a time)",
            )
        require(self.batch_size % n == 0, "batch_size", self.batch_size, f"divisible by {n}")
        require(
            self.batch_size // n <= self.buffer_size,
            "batch_size",
            self.batch_size,
            f"at most num_tasks * buffer_size ({n * self.buffer_size}): a task's share of "
            "the batch must fit in its buffer",
        )

    @property
    def switches(self) -> Switches:
        """What ``algo`` switches on (heads, target, the models acted in)."""
        return ALGORITHMS[self.algo]

    @property
    def num_chunks(self) -> int:
        """Chunks in a run (``max_steps / chunk_steps``; a checkpoint after each)."""
        return self.max_steps // self.chunk_steps

    @property
    def scan_steps(self) -> int:
        """Scan steps in a chunk: each steps every task's ``num_envs`` environments once."""
        return self.chunk_steps // self.num_envs

    def uncertainty_sets(self) -> tuple[UncertaintySet, ...]:
        """Each task's uncertainty set: its ``uncertainty`` spec if given, else by
        ``uncertainty_kind`` (the paper's samples, or evenly spaced)."""
        given = {}
        for spec in self.uncertainty:
            task, made = set_from_spec(spec)
            is_box = isinstance(made, Box)
            given[task] = (
                box_points(made, self.box_samples, self.uncertainty_seed) if is_box else made
            )
        if self.uncertainty_kind == "even":
            default = lambda t: even_set(t, self.num_models)
        else:
            default = lambda t: paper_set(t, self.uncertainty_seed, self.num_models)
        return tuple(given[t] if t in given else default(t) for t in self.tasks)

    def hyperparams(self) -> Hyperparams:
        """The traced fields (:data:`TRACED`) as float32 scalars."""
        return Hyperparams(
            **{name: jnp.asarray(getattr(self, name), jnp.float32) for name in TRACED}
        )


TRACED: tuple[str, ...] = traced_fields(DQNConfig)


def is_box_spec(spec: str) -> bool:
    """Whether ``spec`` reads ``"TASK:field=lo~hi[,field=lo~hi]"``, a box: every axis a
    range ``lo~hi``. Not ``lo:hi`` (``eval_sweep.py --attack``'s box syntax): here that
    is a grid ``lo:hi:n`` missing its ``n``, an error, not a silently continuous set."""
    _, sep, axes = spec.partition(":")
    return bool(sep) and all("~" in a.partition("=")[2] for a in axes.split(","))


def set_from_spec(spec: str) -> tuple[str, UncertaintySet | Box]:
    """A task's set from an ``uncertainty`` spec: a box (:func:`is_box_spec`), else
    :func:`~robust_options.envs.uncertainty.from_spec`'s (a saved set: a box, or the
    :func:`box_points` a box-trained run saved, which stand for their box)."""
    return box_from_spec(spec) if is_box_spec(spec) else from_spec(spec)


def box_points(made: Box, samples: int, seed: int) -> UncertaintySet:
    """The finite set a deep agent holds for a box: the box's vertices (at most 16), its
    centre and ``samples`` seeded uniform points (:func:`robust_options.robust.box_starts`),
    with the box's bounds in its provenance (:func:`box_of`).

    A box's models cannot be enumerated, but acting on ``min_omega Q(s, a, omega)``
    (the episode-static agent), drawing an episode's model (the randomised natures) and
    saving the run's set need a finite one: these points. The targets use the box itself:
    the robust min searches it from these points (never above their min), the
    per-model target draws ``omega`` uniformly from it. The vertices span the box, so
    ``omega``, each field scaled over the set, is the point's unit coordinates.
    """
    unit = robust.box_starts(made.dims, samples, seed=seed).astype(np.float64)
    values = made.lows + unit * (made.highs - made.lows)
    provenance = {
        "kind": "box-points",
        "box": {n: list(b) for n, b in made.bounds.items()},
        "samples": samples,
        "seed": seed,
        "made": dict(made.provenance),
    }
    return UncertaintySet(made.nominal, dict(zip(made.fields, values.T, strict=True)), provenance)


def box_of(model_set: UncertaintySet) -> Box | None:
    """The box a set of :func:`box_points` stands for (``None`` for another set)."""
    if model_set.provenance.get("kind") != "box-points":
        return None
    bounds = {n: tuple(b) for n, b in model_set.provenance["box"].items()}
    return box(model_set.nominal, **bounds)


def _hyperparams_class() -> type:
    """A flax pytree dataclass with one float32 array field per traced config field."""
    namespace = {
        "__annotations__": dict.fromkeys(TRACED, jax.Array),
        "__module__": __name__,
        "__doc__": "The traced hyperparameters of one run (:data:`TRACED`), float32 arrays.\n\n"
        "Built by :meth:`DQNConfig.hyperparams`; stack several (:func:`stack_hyperparams`) "
        "to ``vmap`` training over configs. Integer fields are floats here (exact below "
        "2**24).",
    }
    return struct.dataclass(type("Hyperparams", (), namespace))


Hyperparams = _hyperparams_class()


def stack_hyperparams(configs: Sequence[DQNConfig]) -> Hyperparams:
    """The hyperparameters of ``configs`` stacked on a leading axis (for ``vmap``)."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *(c.hyperparams() for c in configs))


def learning_rate(config: DQNConfig, rate: float | jax.Array) -> float | jax.Array | optax.Schedule:
    """The constant ``rate``, or (``anneal_lr``) a linear decay to 0 at the run's last update.

    ``rate`` may be traced; the decay's length is set by static fields only: the scan
    steps from the first that learns to the last, times the updates each makes (every
    scan step updates once ``train_every <= num_envs``).
    """
    if not config.anneal_lr:
        return rate
    n = config.num_envs
    first = -(-config.learning_starts // n)  # the first scan step that learns (a ceiling)
    due = (config.max_steps // n - first + 1) * n // max(config.train_every, n)
    return optax.linear_schedule(rate, 0.0, max(1, due * config.updates_per_step))
