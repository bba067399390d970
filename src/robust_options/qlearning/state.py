"""The state a deep run carries between steps and chunks: a pytree of arrays only.

Per-task leaves have a leading task axis; per-environment leaves have
``num_tasks * num_envs`` task-major rows (:mod:`~robust_options.qlearning.layout`). Being
arrays only, it checkpoints, resumes and ``vmap``s over seeds like any array pytree.
"""

from __future__ import annotations

from typing import Any

import jax
from flax import struct

from robust_options import envs
from robust_options.nature import NatureState
from robust_options.qlearning import replay
from robust_options.qlearning.config import Hyperparams


@struct.dataclass
class RunnerState:
    """Everything a run carries between steps and chunks: a pytree of arrays only.

    Leaves are per task (leading task axis) or per environment (``num_tasks * num_envs``
    task-major rows, :mod:`~robust_options.qlearning.layout`). ``key`` is raw key data
    (uint32), so the state checkpoints like any array pytree.
    """

    params: Any
    target_params: Any
    opt_state: Any
    buffer: replay.ReplayBuffer
    env_state: envs.EnvState  # leaves (num_tasks * num_envs, ...)
    nature: tuple[NatureState, ...]  # per task: the model each environment acts in
    acting_task: jax.Array  # () the task whose turn it is (``schedule="alternate"``)
    running_return: jax.Array  # (num_tasks * num_envs,) return of the episode in progress
    recent_returns: jax.Array  # (num_tasks, return_window) returns of the last episodes
    episodes: jax.Array  # (num_tasks,) finished episodes, over the task's environments
    env_steps: jax.Array  # (num_tasks,) env steps taken, over the task's environments
    step: jax.Array  # scan steps taken (x num_envs = env steps per task while it is active)
    updates: jax.Array  # gradient updates taken
    key: jax.Array
    hyperparams: Hyperparams  # the traced hyperparameters this run trains with
