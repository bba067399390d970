"""The actor-critic family's config: algorithms by name and every hyperparameter of a run.

One code path, switches (as the deep family): an algorithm is a :class:`ACSwitches`, the
models its environments act in (``nature``), the critic's backup (``critic``) and whether
the policy learns from the worst episodes only (EPOpt). Fields declared ``traced=True``
reach the compiled run as float32 arrays (a sweep over them is one ``vmap``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import ClassVar, Literal

from robust_options.agent_config import AgentConfig
from robust_options.config import (
    field,
    hyperparams_class,
    is_int,
    is_real,
    override,
    require,
    require_positive_int,
    require_positive_real,
    traced_fields,
)


@dataclasses.dataclass(frozen=True)
class ACSwitches:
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


AC_ALGORITHMS: dict[str, ACSwitches] = {
    "ppo": ACSwitches(),
    "ppo-dr": ACSwitches(nature="uniform"),
    "ppo-dr-worst": ACSwitches(nature="worst"),
    "epopt": ACSwitches(nature="uniform", epopt=True),
    "deep-ropi": ACSwitches(critic="min"),
    "deep-ropi-cvar": ACSwitches(critic="cvar"),
    "deep-ropi-eps": ACSwitches(critic="contamination"),
}


@dataclasses.dataclass(frozen=True)
class ACConfig(AgentConfig):
    """Hyperparameters of an actor-critic run; validated on construction.

    The shared fields are :class:`~robust_options.agent_config.AgentConfig`'s. Step counts
    are env steps per task, summed over its ``num_envs`` environments. A PPO iteration
    collects ``num_steps`` steps of every environment, then runs ``num_epochs`` epochs of
    ``num_minibatches`` minibatches; a run is ``max_steps // (num_envs * num_steps)``
    iterations, a chunk ``chunk_steps // (num_envs * num_steps)`` of them (at least one).
    """

    ALGORITHMS: ClassVar[Mapping[str, ACSwitches]] = AC_ALGORITHMS

    algo: str = field("ppo", "the agent: " + ", ".join(AC_ALGORITHMS))
    num_envs: int = override(AgentConfig, "num_envs", 8)
    hidden_size: int = override(AgentConfig, "hidden_size", 64)
    adam_eps: float = override(AgentConfig, "adam_eps", 1e-5)
    max_grad_norm: float = override(AgentConfig, "max_grad_norm", 0.5)
    num_steps: int = field(125, "steps of each environment per iteration")
    num_epochs: int = field(4, "passes over each iteration's data")
    num_minibatches: int = field(4, "minibatches per epoch")
    head_layers: int = field(
        1, "hidden layers of each task's own (1: the paper's option heads, the third layer)"
    )
    activation: Literal["tanh", "relu"] = field("tanh", "the hidden layers' activation")
    normalize_observations: bool = field(
        False, "scale inputs by running mean and variance (saved with the run)"
    )
    gae_lambda: float = field(0.95, "GAE's lambda", traced=True)
    clip_eps: float = field(0.2, "PPO's ratio clip (and the value clip)", traced=True)
    vf_coef: float = field(0.5, "weight of the value loss", traced=True)
    ent_coef: float = field(0.01, "weight of the entropy bonus", traced=True)
    reward_scale: float = field(1.0, "rewards are multiplied by it for learning", traced=True)
    epopt_epsilon: float = field(
        0.3, "epopt: the share of episodes (lowest return) the policy learns from", traced=True
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_numbers(self)

    @property
    def steps_per_iteration(self) -> int:
        """Env steps per task in one iteration."""
        return self.num_envs * self.num_steps

    @property
    def num_iterations(self) -> int:
        return self.max_steps // self.steps_per_iteration

    @property
    def chunk_iterations(self) -> int:
        """Iterations per chunk but maybe the last: ``chunk_steps``' worth, at least one,
        at most the run."""
        return min(max(1, self.chunk_steps // self.steps_per_iteration), self.num_iterations)

    @property
    def chunk_length(self) -> int:
        return self.chunk_iterations * self.steps_per_iteration

    @property
    def num_chunks(self) -> int:
        """Chunks in a run; the last may hold fewer iterations (the others are masked)."""
        return -(-self.num_iterations // self.chunk_iterations)

    @property
    def minibatch_size(self) -> int:
        """Transitions of each task per minibatch."""
        return self.steps_per_iteration // self.num_minibatches

    def notes(self) -> tuple[str, ...]:
        """What the driver prints before training: the steps actually run, and the chunks."""
        steps = self.num_iterations * self.steps_per_iteration
        last = self.num_iterations - (self.num_chunks - 1) * self.chunk_iterations
        if (
            steps == self.max_steps
            and last == self.chunk_iterations
            and (self.chunk_length == min(self.chunk_steps, self.max_steps))
        ):
            return ()
        shorter = f", the last of {last}" if last != self.chunk_iterations else ""
        return (
            f"{self.num_iterations} iterations of {self.steps_per_iteration} env steps per "
            f"task ({steps} of max_steps {self.max_steps}), in {self.num_chunks} chunks of "
            f"{self.chunk_iterations}{shorter}",
        )


TRACED: tuple[str, ...] = traced_fields(ACConfig)
# The traced fields as the run takes them (float32 arrays), generated from TRACED.
Hyperparams = hyperparams_class(ACConfig)


def _check_numbers(c: ACConfig) -> None:
    require_positive_int(c, "num_steps", "num_epochs", "num_minibatches")
    require(is_int(c.head_layers) and c.head_layers >= 0, "head_layers", c.head_layers, ">= 0")
    require(c.activation in ("tanh", "relu"), "activation", c.activation, "'tanh' or 'relu'")
    norm = c.normalize_observations
    require(isinstance(norm, bool), "normalize_observations", norm, "a bool")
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
    require_positive_real(c, "reward_scale")
    lam, eps = c.gae_lambda, c.epopt_epsilon
    require(is_real(lam) and 0 <= lam <= 1, "gae_lambda", lam, "in [0, 1]")
    require(is_real(eps) and 0 < eps <= 1, "epopt_epsilon", eps, "in (0, 1]")
    for name in ("clip_eps", "vf_coef", "ent_coef"):
        value = getattr(c, name)
        require(is_real(value) and value >= 0, name, value, "a finite number >= 0")
