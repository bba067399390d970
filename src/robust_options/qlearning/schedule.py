"""Which tasks act and learn at a step: the episode budget, and whose turn it is.

``schedule="lockstep"`` (the default): every task within its episode budget acts and
learns at every step. ``schedule="alternate"`` is the paper's alternating optimisation:
the tasks take turns, one episode each; only the acting task steps (the others are
masked, so a step costs as much as in lockstep) and only the head whose turn it is
learns. A step collects before it updates, so at the step where the acting task's
episode ends the turn has already passed: that step's update trains the next task's
head. The episode budget ``total_episodes`` is split equally between the tasks: a task
stops acting after its share, and training stops when every task has, or at ``max_steps``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from robust_options.qlearning.config import DQNConfig
from robust_options.qlearning.state import RunnerState


def episodes_per_task(config: DQNConfig) -> int | None:
    """Each task's share of ``total_episodes``; ``None``: no episode cap."""
    total = config.total_episodes
    return None if total is None else total // len(config.tasks)


def active(config: DQNConfig, runner: RunnerState) -> jax.Array:
    """Per task: still within the run's steps (a longer last chunk's steps past them are
    masked) and its episode budget."""
    within = jnp.broadcast_to(runner.step < config.total_scan_steps, runner.episodes.shape)
    quota = episodes_per_task(config)
    return within if quota is None else within & (runner.episodes < quota)


def acting(config: DQNConfig, runner: RunnerState) -> jax.Array:
    """Per task: within its budget, and its turn. A step collects in the tasks this gives
    before the step, and updates the heads it gives after the turn has passed."""
    within = active(config, runner)
    if config.schedule != "alternate":
        return within
    return within & (jnp.arange(len(config.tasks)) == runner.acting_task)


def next_turn(config: DQNConfig, runner: RunnerState, episodes_before: jax.Array) -> jax.Array:
    """The task acting next: after the acting task's episode ends, the next task (in
    order, cyclically) still within its budget; else the same one."""
    n = len(config.tasks)
    turn = runner.acting_task
    ended = runner.episodes[turn] > episodes_before[turn]
    after = (turn + 1 + jnp.arange(n)) % n
    within = active(config, runner)
    following = after[jnp.argmax(within[after])]
    return jnp.where(ended & jnp.any(within), following, turn)
