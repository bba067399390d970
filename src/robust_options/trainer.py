"""The one contract every algorithm family gives the driver (``runner.run``) and the sweeps.

A family (``deep``, ``linear``) turns a validated config into a :class:`Trainer`: pure,
jittable ``init`` / ``run_chunk`` functions for one seed (PureJaxRL's ``make_train``, split
into chunks so that a run checkpoints and resumes between them), the learned policy of a
seed, and the uncertainty sets it trains against. The sets are built once, by the family's
``build``, and handed to the agent, so the sets a run saves (``uncertainty/*.json``) are by
construction the ones it trained on.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import jax

from robust_options.envs.sets import UncertaintySet
from robust_options.evaluate import Policy

# What each metric a ``run_chunk`` may report counts: one meaning per name in every
# family, so that metrics.csv, the progress line and curves.png (the panels' titles) read
# alike for every --algo. A per-task metric is a vector over :attr:`Trainer.tasks` (a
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


@dataclasses.dataclass(frozen=True)
class Trainer:
    """What a family gives the driver.

    Attributes:
      init: ``init(key) -> state`` for one seed; ``state`` is a pytree of arrays.
      run_chunk: ``run_chunk(state) -> (state, metrics)`` for one seed. ``metrics`` maps
        names of :data:`METRICS` to scalars or to vectors over :attr:`tasks`; it holds
        :data:`REQUIRED_METRICS`.
      num_chunks: how many chunks make the whole run.
      policy: ``policy(state, task_index) -> policy(key, obs) -> action`` for one seed:
        greedy for the Q-learners, the ASAP policy's own draw for the linear agents.
      uncertainty: the uncertainty set of each task it trains against, by task name, in
        the order of ``policy``'s task index; each set's ``nominal`` is the model acted in.
      progress: the metrics shown in the progress line (default: all but the flags).
      notes: lines for the driver to print before training: what the family chose for
        the user (the deep family's chunk length where ``chunk_steps`` does not divide
        ``max_steps``).
    """

    init: Callable[[jax.Array], Any]
    run_chunk: Callable[[Any], tuple[Any, Mapping[str, jax.Array]]]
    num_chunks: int
    policy: Callable[[Any, int], Policy]
    uncertainty: Mapping[str, UncertaintySet]
    progress: tuple[str, ...] | None = None
    notes: tuple[str, ...] = ()

    @property
    def tasks(self) -> tuple[str, ...]:
        """Task names, in the order of ``policy``'s task index."""
        return tuple(self.uncertainty)

    def train(self, key: jax.Array) -> tuple[Any, Mapping[str, jax.Array]]:
        """The whole run: ``init`` and every chunk under one ``scan``; metrics get a chunk axis."""
        return jax.lax.scan(
            lambda state, _: self.run_chunk(state), self.init(key), length=self.num_chunks
        )


@dataclasses.dataclass(frozen=True)
class Built:
    """A configured algorithm: its validated config (saved in config.json) and trainer."""

    config: Any
    trainer: Trainer


@dataclasses.dataclass(frozen=True)
class Family:
    """A config dataclass and how to build each of its ``algos`` from it.

    ``build(algo, overrides)`` validates the config, builds every uncertainty set once and
    returns a :class:`Built`; ``fixed`` names the config fields the algorithm's name sets.
    """

    config_cls: type
    algos: tuple[str, ...]
    build: Callable[[str, dict[str, Any]], Built]
    fixed: tuple[str, ...] = ()
