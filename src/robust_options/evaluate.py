"""Batched evaluation: returns of a policy over a grid of models x episodes.

An episode is a ``lax.while_loop`` of ``env.step_env`` (no auto-reset) that stops at
termination or at ``params.max_steps_in_episode``; ``vmap`` over episodes and over a
batched params grid turns one policy into a whole robustness sweep in one compiled call
(rejax's evaluation, with params as one more axis).

Common random numbers: episode ``e`` starts from the same initial state (and draws the
same policy keys) at every grid point and for every policy evaluated with the same
``key``, so differences between settings and between agents are not sampling noise.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

Policy = Callable[[jax.Array, jax.Array], jax.Array]  # (key, obs) -> action


def episode_return(
    env: Any, policy: Policy, params: Any, key: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Undiscounted return and length of one episode of ``policy`` in model ``params``."""
    reset_key, policy_key = jax.random.split(key)
    obs, state = env.reset(reset_key, params)

    def not_finished(carry):
        return ~carry[3]

    def one_step(carry):
        obs, state, ret, _ = carry
        action = policy(jax.random.fold_in(policy_key, state.time), obs)
        obs, state, reward, terminated, truncated = env.step_env(state, action, params)
        return obs, state, ret + reward, terminated | truncated

    init = (obs, state, jnp.zeros((), jnp.float32), jnp.zeros((), bool))
    _, state, ret, _ = jax.lax.while_loop(not_finished, one_step, init)
    return ret, state.time


def evaluate_grid(
    env: Any, policy: Policy, params_grid: Any, key: jax.Array, num_episodes: int
) -> tuple[jax.Array, jax.Array]:
    """Returns and lengths, each of shape ``(grid_size, num_episodes)``.

    Args:
      env: the environment.
      policy: ``policy(key, obs) -> action`` (greedy policies ignore ``key``).
      params_grid: batched params, leading axis = settings (``UncertaintySet.params``).
      key: drives initial states and policy noise, shared by every setting (CRN).
      num_episodes: episodes per setting.
    """
    episode_keys = jax.random.split(key, num_episodes)
    per_episode = jax.vmap(lambda p, k: episode_return(env, policy, p, k), in_axes=(None, 0))
    return jax.vmap(per_episode, in_axes=(0, None))(params_grid, episode_keys)
