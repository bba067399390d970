"""The actor-critic family's config: algorithms by name and every hyperparameter of a run.

One code path, switches (as the deep family): an algorithm is a :class:`Switches`, the
models its environments act in (``nature``), the critic's backup (``critic``) and whether
the policy learns from the worst episodes only (EPOpt). Fields declared ``traced=True``
reach the compiled run as float32 arrays (a sweep over them is one ``vmap``).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from robust_options import envs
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
from robust_options.envs.sets import UncertaintySet


@dataclasses.dataclass(frozen=True)
class Switches:
    """What distinguishes the actor-critic algorithms.

    Attributes:
      nature: the models the environments act in: ``"nominal"``; ``"uniform"``, one drawn
        per environment at every reset (domain randomisation; over a box, uniform in it);
        ``"worst"``, at every reset with probability ``worst_model_rate`` the held model of
        lowest recent return, else a uniform draw (the episode-static adversary of
        ``dr-worst``).
      critic: the one-step backup of the value target and of GAE: ``"nominal"``, the
        transition stepped; or a reduction (:data:`robust_options.robust.REDUCTIONS`:
        ``"min"``, ``"cvar"``, ``"contamination"``) of the backups of every model of the
        set from the same ``(s, a)``: the paper's robust TD error in its actor-critic form.
      epopt: the policy loss keeps only the worst ``epopt_epsilon`` share of episodes by
        return (EPOpt, Rajeswaran et al. 2017); the critic learns from all of them.
    """

    nature: Literal["nominal", "uniform", "worst"] = "nominal"
    critic: Literal["nominal", "min", "cvar", "contamination"] = "nominal"
    epopt: bool = False


ALGORITHMS: dict[str, Switches] = {
    "ppo": Switches(),
    "ppo-dr": Switches(nature="uniform"),
    "ppo-dr-worst": Switches(nature="worst"),
    "epopt": Switches(nature="uniform", epopt=True),
    "deep-ropi": Switches(critic="min"),
    "deep-ropi-cvar": Switches(critic="cvar"),
    "deep-ropi-eps": Switches(critic="contamination"),
}


@dataclasses.dataclass(frozen=True)
class ACConfig:
    """Hyperparameters of an actor-critic run; validated on construction.

    Step counts are env steps per task, summed over its ``num_envs`` environments. A PPO
    iteration collects ``num_steps`` steps of every environment, then runs ``num_epochs``
    epochs of ``num_minibatches`` minibatches; a run is ``max_steps // (num_envs *
    num_steps)`` iterations.
    """

    algo: str = field("ppo", "the agent: " + ", ".join(ALGORITHMS))
    plugins: tuple[str, ...] = field(
        (), "modules (names or .py paths) that register tasks, imported before the config"
    )
    tasks: tuple[str, ...] = field(("CartPole", "Acrobot"), "tasks learnt in one network")
    max_steps: int = field(150_000, "env steps per task: the length of a run")
    chunk_steps: int = field(15_000, "env steps per task between checkpoints (at most)")
    num_models: int = field(5, "sampled models in each task's set (the paper: 5), plus nominal")
    uncertainty_seed: int = field(0, "seed of the sampled uncertainty sets")
    uncertainty_kind: Literal["sampled", "even"] = field(
        "sampled", "'sampled': the paper's distribution; 'even': evenly spaced over its range"
    )
    uncertainty: tuple[str, ...] = field(
        (), "a task's own set, replacing its uncertainty_kind set: " + specs.GRAMMAR
    )
    box_samples: int = field(4, "a box's seeded points held beside its vertices and centre")
    num_envs: int = field(8, "parallel environments per task")
    num_steps: int = field(125, "steps of each environment per iteration")
    num_epochs: int = field(4, "passes over each iteration's data")
    num_minibatches: int = field(4, "minibatches per epoch")
    hidden_size: int = field(64, "width of the hidden layers")
    head_layers: int = field(
        1, "hidden layers of each task's own (1: the paper's option heads, the third layer)"
    )
    activation: Literal["tanh", "relu"] = field("tanh", "the hidden layers' activation")
    normalize_observations: bool = field(
        False, "scale inputs by running mean and variance (saved with the run)"
    )
    learning_rate: float = field(2.5e-4, "Adam's step size", traced=True)
    anneal_lr: bool = field(True, "decay the learning rate linearly to 0 over the run")
    adam_eps: float = field(1e-5, "Adam's epsilon", traced=True)
    max_grad_norm: float = field(0.5, "global-norm gradient clipping threshold", traced=True)
    gamma: float = field(0.99, "discount", traced=True)
    gae_lambda: float = field(0.95, "GAE's lambda", traced=True)
    clip_eps: float = field(0.2, "PPO's ratio clip (and the value clip)", traced=True)
    vf_coef: float = field(0.5, "weight of the value loss", traced=True)
    ent_coef: float = field(0.01, "weight of the entropy bonus", traced=True)
    reward_scale: float = field(1.0, "rewards are multiplied by it for learning", traced=True)
    cvar_alpha: float = field(
        0.5, "deep-ropi-cvar: the mean of the worst ceil(alpha K) of K backups", traced=True
    )
    contamination: float = field(
        0.5, "deep-ropi-eps: (1 - eps) nominal backup + eps worst backup", traced=True
    )
    epopt_epsilon: float = field(
        0.3, "epopt: the share of episodes (lowest return) the policy learns from", traced=True
    )
    worst_model_rate: float = field(
        0.5, "ppo-dr-worst: share of episodes acted in the worst recent model", traced=True
    )
    return_window: int = field(20, "episodes averaged in the episode_return metric")

    def __post_init__(self) -> None:
        require(self.algo in ALGORITHMS, "algo", self.algo, f"one of {sorted(ALGORITHMS)}")
        _check_tasks(self)
        _check_numbers(self)
        for spec in self.uncertainty:
            task, _, _ = specs.config_spec(spec)
            require(task in self.tasks, "uncertainty", spec, f"a set of one of {self.tasks}")

    @property
    def switches(self) -> Switches:
        return ALGORITHMS[self.algo]

    @property
    def steps_per_iteration(self) -> int:
        """Env steps per task in one iteration."""
        return self.num_envs * self.num_steps

    @property
    def num_iterations(self) -> int:
        return self.max_steps // self.steps_per_iteration

    @property
    def chunk_iterations(self) -> int:
        """Iterations per chunk: the most, at most ``chunk_steps``' worth, that divide the
        run (one compiled chunk runs them all)."""
        most = max(1, self.chunk_steps // self.steps_per_iteration)
        return max(d for d in range(1, most + 1) if self.num_iterations % d == 0)

    @property
    def num_chunks(self) -> int:
        return self.num_iterations // self.chunk_iterations

    @property
    def minibatch_size(self) -> int:
        """Transitions of each task per minibatch."""
        return self.steps_per_iteration // self.num_minibatches

    def uncertainty_sets(self) -> tuple[UncertaintySet, ...]:
        """Each task's set: its ``uncertainty`` spec (a box as its held points), else by
        ``uncertainty_kind``; as the deep family builds them."""
        return specs.sets_for(
            self.tasks,
            self.uncertainty,
            self.uncertainty_kind,
            self.num_models,
            self.uncertainty_seed,
            self.box_samples,
        )

    def notes(self) -> tuple[str, ...]:
        """What the driver prints before training: the steps actually run."""
        steps = self.num_iterations * self.steps_per_iteration
        if steps == self.max_steps and self.chunk_iterations * self.steps_per_iteration == (
            min(self.chunk_steps, self.max_steps)
        ):
            return ()
        return (
            f"{self.num_iterations} iterations of {self.steps_per_iteration} env steps per "
            f"task ({steps} of max_steps {self.max_steps}), in {self.num_chunks} chunks of "
            f"{self.chunk_iterations}",
        )


TRACED: tuple[str, ...] = traced_fields(ACConfig)
# The traced fields as the run takes them (float32 arrays), generated from TRACED.
Hyperparams = hyperparams_class(ACConfig)


def _check_tasks(c: ACConfig) -> None:
    tasks = c.tasks
    require(isinstance(tasks, tuple) and len(tasks) > 0, "tasks", tasks, "a non-empty tuple")
    for task in tasks:
        require(task in envs.REGISTRY, "tasks", task, f"one of {sorted(envs.REGISTRY)}")
    require(len(set(tasks)) == len(tasks), "tasks", tasks, "free of duplicates")


def _check_numbers(c: ACConfig) -> None:
    require_positive_int(c, "max_steps", "chunk_steps", "num_models", "num_envs", "num_steps")
    require_positive_int(c, "num_epochs", "num_minibatches", "hidden_size", "return_window")
    require(is_int(c.box_samples) and c.box_samples >= 0, "box_samples", c.box_samples, ">= 0")
    require(is_int(c.head_layers) and c.head_layers >= 0, "head_layers", c.head_layers, ">= 0")
    require(c.activation in ("tanh", "relu"), "activation", c.activation, "'tanh' or 'relu'")
    for name in ("anneal_lr", "normalize_observations"):
        require(isinstance(getattr(c, name), bool), name, getattr(c, name), "a bool")
    require(
        c.max_steps >= c.steps_per_iteration,
        "max_steps",
        c.max_steps,
        f"at least one iteration, num_envs * num_steps = {c.steps_per_iteration}",
    )
    require(
        c.steps_per_iteration % c.num_minibatches == 0,
        "num_minibatches",
        c.num_minibatches,
        f"a divisor of num_envs * num_steps ({c.steps_per_iteration})",
    )
    require(
        c.num_envs <= c.return_window,
        "num_envs",
        c.num_envs,
        f"at most return_window ({c.return_window})",
    )
    require_positive_real(c, "learning_rate", "adam_eps", "max_grad_norm", "reward_scale")
    for name in ("gamma", "gae_lambda", "contamination", "worst_model_rate"):
        value = getattr(c, name)
        require(is_real(value) and 0 <= value <= 1, name, value, "in [0, 1]")
    for name in ("cvar_alpha", "epopt_epsilon"):
        value = getattr(c, name)
        require(is_real(value) and 0 < value <= 1, name, value, "in (0, 1]")
    for name in ("clip_eps", "vf_coef", "ent_coef"):
        value = getattr(c, name)
        require(is_real(value) and value >= 0, name, value, "a finite number >= 0")
