"""The one contract every algorithm family returns from ``make_train``: an :class:`Algorithm`.

An :class:`Algorithm` is PureJaxRL's ``make_train`` split into chunks, so that a run
checkpoints and resumes between them: pure, jittable ``init(key, hyperparams)`` and
``run_chunk(state)`` for one seed, the uncertainty set of each task, the traced
hyperparameters (a pytree generated from the config's ``traced=True`` fields,
:func:`~robust_options.config.hyperparams_of`), and the learned :class:`Policy` of a seed.
Runs, resume, sweeps, the audit and the search use nothing else, so a family is one
:class:`Family` registered in :mod:`robust_options.algorithms`.

A policy carries state through an episode, ``act(key, obs, carry) -> (action, carry)``,
from ``start(model)`` at the episode's start: a memoryless policy carries nothing, a
reference that is told the model carries it (UP-OSI's universal policy), a history-based
agent its last observations.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp

from robust_options.config import hyperparams_of

if TYPE_CHECKING:  # importing the environments starts jax's backends: evaluate.py must not
    from robust_options.envs.environment import Environment
    from robust_options.envs.sets import UncertaintySet

# What each metric a ``run_chunk`` may report counts: one meaning per name in every
# family, so that metrics.csv, the progress line and curves.png (the panels' titles) read
# alike for every --algo. A per-task metric is a vector over :attr:`Algorithm.tasks` (a
# multi-task agent's ``env_steps``, say); a new metric is declared here first.
METRICS: dict[str, str] = {
    "env_steps": "env steps since the start (a task's parallel environments summed)",
    "episodes": "episodes finished since the start",
    "chunk_episodes": "episodes finished in the chunk",
    "episode_return": "mean return of the last return_window episodes",
    "chunk_return": "mean return of the episodes finished in the chunk",
    "loss": "loss, mean over the chunk's updates",
    "updates": "gradient updates since the start",
    "epsilon": "exploration epsilon at the chunk's end",
    "td_error_abs": "|TD error|, mean over the chunk",
    "value": "value estimate, mean over the chunk",
    "entropy": "policy entropy, mean over the chunk",
    "rpvi_iterations": "RPVI iterations, mean over the chunk",
    "rpvi_residual": "RPVI residual, max over the chunk",
    "rpvi_contraction": "RPVI contraction, max over the chunk",
    "rpvi_failures": "RPVI runs in the chunk that did not converge (a failure)",
    "grad_norm": "policy gradient norm, mean over the chunk",
    "nonfinite_loss": "a loss or TD error in the chunk was not finite (a failure)",
    "first_nonfinite_step": "env step of the first non-finite loss, -1 if none (a failure)",
    "done": "the run's budget is spent (training stops once every seed's is)",
}
# Metrics every ``run_chunk`` reports (besides its own).
REQUIRED_METRICS = ("env_steps", "nonfinite_loss", "done")


def no_carry(model: Any) -> tuple[()]:
    """The start of a memoryless policy's episode: nothing to carry."""
    del model
    return ()


@dataclasses.dataclass(frozen=True)
class Policy:
    """A learned policy of one seed on one task.

    Attributes:
      act: ``act(key, obs, carry) -> (action, carry)``; greedy policies ignore ``key``.
      start: ``start(model) -> carry``, the carry at the start of an episode in model
        ``model`` (a params pytree). Only a reference that is told the model may keep the
        model itself (:func:`told`): privileged information, not a deployable agent.
    """

    act: Callable[[jax.Array, jax.Array, Any], tuple[jax.Array, Any]]
    start: Callable[[Any], Any] = no_carry


def memoryless(act: Callable[[jax.Array, jax.Array], jax.Array]) -> Policy:
    """The :class:`Policy` of ``act(key, obs) -> action``."""
    return Policy(lambda key, obs, carry: (act(key, obs), carry))


def told(act: Callable[[jax.Array, jax.Array, Any], jax.Array]) -> Policy:
    """The :class:`Policy` of ``act(key, obs, model) -> action``, told each episode's model
    (UP-OSI's universal policy, Yu et al. 2017; TC-RMDP's "Oracle", Zouitine et al. 2024):
    a reference for regret."""
    return Policy(lambda key, obs, model: (act(key, obs, model), model), start=lambda m: m)


def as_policy(policy: Policy | Callable[[jax.Array, jax.Array], jax.Array]) -> Policy:
    """``policy``, a plain ``policy(key, obs) -> action`` taken as :func:`memoryless`."""
    return policy if isinstance(policy, Policy) else memoryless(policy)


@dataclasses.dataclass(frozen=True)
class Algorithm:
    """A configured algorithm: everything the driver, the sweeps, the audit and the search use.

    Attributes:
      config: the validated config (saved in config.json).
      sets: each task's uncertainty set, by task name, in the order of ``policy``'s task
        index; each set's ``nominal`` is the model the task's evaluation acts in.
      init: ``init(key, hyperparams) -> state`` for one seed; ``state`` is a pytree of
        arrays that holds ``hyperparams`` (:attr:`hyperparams`' structure).
      run_chunk: ``run_chunk(state) -> (state, metrics)`` for one seed. ``metrics`` maps
        names of :data:`METRICS` to scalars or to vectors over :attr:`tasks`; it holds
        :data:`REQUIRED_METRICS`.
      num_chunks: how many chunks make the whole run.
      policy: ``policy(state, task_index) -> Policy`` for one seed: greedy for the
        Q-learners and the actor-critic, the ASAP policy's own draw for the linear agents.
      progress: the metrics shown in the progress line (default: all but the flags).
      notes: lines for the driver to print before training: what the family chose for
        the user (the steps actually run, where the budget is not a whole number of chunks).
    """

    config: Any
    sets: Mapping[str, UncertaintySet]
    init: Callable[[jax.Array, Any], Any]
    run_chunk: Callable[[Any], tuple[Any, Mapping[str, jax.Array]]]
    num_chunks: int
    policy: Callable[[Any, int], Policy]
    progress: tuple[str, ...] | None = None
    notes: tuple[str, ...] = ()

    @property
    def tasks(self) -> tuple[str, ...]:
        """Task names, in the order of ``policy``'s task index."""
        return tuple(self.sets)

    @property
    def envs(self) -> tuple[Environment, ...]:
        """Each task's environment, in :attr:`tasks` order."""
        from robust_options.envs import make

        return tuple(make(task) for task in self.tasks)

    @property
    def hyperparams(self) -> Any:
        """The config's traced hyperparameters, as ``init`` takes them (none without a config)."""
        return () if self.config is None else hyperparams_of(self.config)

    def stack(self, configs: Sequence[Any]) -> Any:
        """The hyperparameters of ``configs`` (this config's class) on a leading axis."""
        return jax.tree.map(lambda *x: jnp.stack(x), *(hyperparams_of(c) for c in configs))

    def start(self, key: jax.Array, hyperparams: Any = None) -> Any:
        """``init(key, hyperparams)``, with this config's hyperparameters by default."""
        return self.init(key, self.hyperparams if hyperparams is None else hyperparams)

    def train(self, key: jax.Array, hyperparams: Any = None) -> tuple[Any, Mapping[str, Any]]:
        """The whole run: ``init`` and every chunk under one ``scan``; metrics get a chunk axis."""
        return jax.lax.scan(
            lambda state, _: self.run_chunk(state),
            self.start(key, hyperparams),
            length=self.num_chunks,
        )


def default_configure(config_cls: type) -> Callable[[str, dict[str, Any]], Any]:
    """``configure(algo, overrides)`` of a config class whose ``algo`` field names the algorithm."""
    return lambda algo, overrides: config_cls(**{**overrides, "algo": algo})


@dataclasses.dataclass(frozen=True)
class Family:
    """A config class, its algorithms by name, and how to build each.

    Attributes:
      name: the family's name (``algorithms.FAMILIES``' key).
      config_cls: the config dataclass; its fields are the CLI's flags.
      algos: the ``--algo`` names it builds.
      configure: ``configure(algo, overrides) -> config``, validated.
      make_train: ``make_train(config, axis_name=None) -> Algorithm``; ``axis_name`` names
        the ``vmap`` axis over runs of a search, for families whose conds share their
        predicates over it.
      fixed: the config fields the algorithm's name sets (not flags).
    """

    name: str
    config_cls: type
    algos: tuple[str, ...]
    configure: Callable[[str, dict[str, Any]], Any]
    make_train: Callable[..., Algorithm]
    fixed: tuple[str, ...] = ()
