"""An adversary over the box inside training: the worst models found so far, a growing set.

IWOCS (Zouitine et al., 2024) solves a robust MDP as a sequence of static worst-case
problems: find the model in which the current policy does worst, add it to the set the
policy trains against, repeat. Here, before every chunk but the first, each task whose
models are drawn from a box scores ``adversary_candidates`` models of the box
(:func:`~robust_options.envs.boxes.face_biased_units`, as the audit explores) on
``adversary_episodes`` greedy episodes of the current policy, common to every candidate,
and adds the ``adversary_found`` of lowest mean return to the task's found set. The
``"worst"`` nature's share of the episodes (``worst_model_rate``, traced) then acts in a
model drawn uniformly from that set, not at the worst held point
(:func:`~robust_options.qlearning.acting.found_draws`). The set only
grows, and only with models of the box; it lives in the runner state, so it is saved,
resumed and vmapped with the run. All of it is one jitted function of the state.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from robust_options.envs.boxes import Box, face_biased_units
from robust_options.evaluate import evaluate_episodes
from robust_options.qlearning.agent import Agent
from robust_options.qlearning.layout import split_keys
from robust_options.qlearning.state import RunnerState


def enabled(agent: Agent) -> bool:
    """Whether the run keeps an adversary's found set (``adversary_found > 0``)."""
    return agent.config.adversary_found > 0


def worst_candidates(
    agent: Agent, params: Any, task: int, made: Box, key: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """The ``adversary_found`` candidates of lowest mean greedy return in ``task`` and
    their means: ``(found, d)`` unit coordinates and ``(found,)``."""
    c = agent.config
    unit_key, episode_key = jax.random.split(key)
    unit = face_biased_units(unit_key, c.adversary_candidates, made.dims)
    policy = agent.greedy_policy(params, task)
    episodes = split_keys(episode_key, c.adversary_episodes)
    returns, _ = evaluate_episodes(agent.envs[task], policy, made.at_unit(unit), episodes)
    means = returns.mean(axis=1)
    worst = jnp.argsort(means)[: c.adversary_found]
    return unit[worst], means[worst]


def extend(agent: Agent, runner: RunnerState) -> RunnerState:
    """``runner`` with each boxed task's worst candidates against its current greedy
    policy appended to its found set (:func:`worst_candidates`), once past the first
    chunk and while the set has room."""
    c = agent.config
    key = jax.random.fold_in(jax.random.wrap_key_data(runner.key), 7)
    natures = list(runner.nature)
    for k, task_nature in enumerate(agent.natures):
        if not task_nature.found:
            continue
        state = natures[k]
        room = (runner.step > 0) & (state.found_count + c.adversary_found <= task_nature.found)
        made = task_nature.box
        unit, _ = worst_candidates(agent, runner.params, k, made, jax.random.fold_in(key, k))
        start = jnp.where(room, state.found_count, task_nature.found)  # else dropped
        rows = start + jnp.arange(c.adversary_found)
        natures[k] = state.replace(
            found_unit=state.found_unit.at[rows].set(unit, mode="drop"),
            found_count=jnp.where(room, state.found_count + c.adversary_found, state.found_count),
        )
    return runner.replace(nature=tuple(natures))
