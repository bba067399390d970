"""Acting for the actor-critic: each task's environments, the models they act in, returns.

Every environment acts in the model its task's nature (:mod:`robust_options.nature`)
holds for it, drawn at each reset by the algorithm's kind: the nominal model; a uniform
draw from the set, or from the box a set of held points stands for (domain randomisation,
EPOpt); or, with probability ``worst_model_rate``, the held model of lowest recent return
(the episode-static adversary). An episode's end draws the next model first, then resets
in it, as in every family.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from robust_options import nature
from robust_options.actor_critic.config import ACConfig, Hyperparams
from robust_options.envs.environment import EnvState

NORMALIZED_CLIP = 10.0  # normalised inputs are clipped to +- this


@struct.dataclass
class Normalizer:
    """Running mean and variance of the (padded) observations (Chan et al.'s parallel
    update), saved with the run so that a resumed run and a sweep see its statistics."""

    mean: jax.Array
    var: jax.Array
    count: jax.Array

    @classmethod
    def empty(cls, size: int) -> Normalizer:
        return cls(jnp.zeros((size,)), jnp.ones((size,)), jnp.float32(1e-4))

    def apply(self, obs: jax.Array) -> jax.Array:
        z = (obs - self.mean) / jnp.sqrt(self.var + 1e-8)
        return jnp.clip(z, -NORMALIZED_CLIP, NORMALIZED_CLIP)

    def update(self, obs: jax.Array) -> Normalizer:
        """The statistics with ``obs`` (``(..., size)``) added."""
        x = obs.reshape(-1, obs.shape[-1])
        n, mean, var = x.shape[0], jnp.mean(x, 0), jnp.var(x, 0)
        total = self.count + n
        delta = mean - self.mean
        new_mean = self.mean + delta * n / total
        m2 = self.var * self.count + var * n + delta**2 * self.count * n / total
        return Normalizer(new_mean, m2 / total, total)


@struct.dataclass
class TaskState:
    """One task's ``num_envs`` environments, their nature and episode statistics."""

    env_state: EnvState
    obs: jax.Array  # (N, obs_size), raw
    nature: nature.NatureState  # the model each environment acts in
    running_return: jax.Array  # (N,)
    recent_returns: jax.Array  # (return_window,), a ring of finished episodes' returns
    episodes: jax.Array  # () finished episodes
    normalizer: Normalizer


def init_task(
    config: ACConfig,
    env: Any,
    task_nature: nature.Nature,
    input_size: int,
    key: jax.Array,
    hp: Hyperparams,
) -> TaskState:
    """Every environment of a task reset in its nature's first draw; ``input_size``: the
    padded observation's, which the normaliser tracks."""
    state, obs, env_state = nature.start_task(task_nature, env, key, hp)
    return TaskState(
        env_state=env_state,
        obs=obs,
        nature=state,
        running_return=jnp.zeros((config.num_envs,)),
        recent_returns=jnp.zeros((config.return_window,)),
        episodes=jnp.int32(0),
        normalizer=Normalizer.empty(input_size),
    )


def step(
    config: ACConfig,
    env: Any,
    task_nature: nature.Nature,
    ts: TaskState,
    action: jax.Array,
    key: jax.Array,
    hp: Hyperparams,
) -> tuple[TaskState, tuple[jax.Array, ...]]:
    """One step of every environment; finished ones reset in a freshly drawn model.

    Returns the new state and ``(next_obs, reward, terminated, done)``, ``next_obs`` the
    observation reached before any reset (the bootstrap of a truncated episode).
    """
    next_obs, env_state, reward, terminated, truncated = jax.vmap(env.step_env)(
        ts.env_state, action, ts.nature.params
    )
    done = terminated | truncated
    ret = ts.running_return + reward
    state, env_state, obs = nature.end_episodes(
        task_nature, ts.nature, env, env_state, next_obs, ret, done, key, hp, config.return_window
    )
    ts = ts.replace(
        env_state=env_state,
        obs=obs,
        nature=state,
        running_return=jnp.where(done, 0.0, ret),
        recent_returns=nature.push_returns(ts.recent_returns, ts.episodes, ret, done),
        episodes=ts.episodes + jnp.sum(done).astype(jnp.int32),
    )
    return ts, (next_obs, reward, terminated, done)
