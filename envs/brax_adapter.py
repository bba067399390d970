"""Our functional environments as brax ``Env`` objects, for brax's training wrappers.

brax is an extra: ``pip install "robust-options[brax]"``.

>>> from brax.envs.wrappers import training
>>> from robust_options import envs
>>> from robust_options.envs.brax_adapter import BraxEnv
>>> env = BraxEnv(envs.make("CartPole"), envs.CartPoleParams(length=2.0))
>>> env = training.wrap(env, episode_length=200)  # Vmap + Episode + AutoReset wrappers
>>> state = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), 256))
>>> state = jax.jit(env.step)(state, jnp.zeros(256, jnp.int32))

One concern per layer, as brax intends:

* :class:`BraxEnv` is the bare environment: ``step`` is ``Environment.step_env`` with
  ``done = terminated``. It never truncates and never resets; our ``EnvState`` is the
  brax ``State.pipeline_state``.
* ``EpisodeWrapper`` adds the time limit (``episode_length``, normally
  ``params.max_steps_in_episode``) and reports it in ``info["truncation"]``;
  ``AutoResetWrapper`` resets finished lanes; ``VmapWrapper`` batches.

Actions are discrete: one integer index per environment (``action_size`` is the number
of actions). Brax's ``AutoResetWrapper`` restores each lane's *first* initial state
rather than drawing a new one; ``Environment.step`` resamples, if that matters.

Per-environment params use brax's own mechanism for per-environment physics: the params
are the adapter's ``sys``, so ``training.wrap(env, ..., randomization_fn=fn)`` (brax's
``DomainRandomizationVmapWrapper``) steps lane ``i`` with model ``i`` when
``fn(params)`` returns ``(batched_params, in_axes)``, e.g. an uncertainty set's params
and ``jax.tree.map(lambda _: 0, batched_params)``.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

try:
    from brax.envs.base import Env, State
except ImportError as err:  # the core does not need brax; say how to get it
    raise ImportError(
        f'the brax adapter needs brax ({err}); install it with `pip install "robust-options[brax]"`'
    ) from err

from robust_options.envs import check_single_model
from robust_options.envs.environment import Environment


def _check_action(action: jax.Array) -> jax.Array:
    """``action`` as one integer index; raises on a float or batched action (at trace time)."""
    action = jnp.asarray(action)
    if not jnp.issubdtype(action.dtype, jnp.integer):
        raise TypeError(f"actions are discrete indices and must be integers, got {action.dtype}")
    if action.shape != ():
        raise ValueError(
            f"one environment takes one action index, got shape {action.shape}; "
            "batch environments with brax's VmapWrapper"
        )
    return action


class BraxEnv(Env):
    """A brax ``Env`` that steps one of our environments with fixed params.

    Args:
      env: the functional environment, e.g. ``robust_options.envs.make("Acrobot")``.
      params: its model (one model); ``None`` for ``env.default_params``. Stored as
        ``sys``, brax's name for the model, which brax's domain-randomisation wrapper
        replaces per lane.
    """

    def __init__(self, env: Environment, params: Any = None) -> None:
        self.env = env
        self.sys = env.default_params if params is None else params
        check_single_model(self.sys)

    def reset(self, rng: jax.Array) -> State:
        """A fresh episode drawn with ``rng`` (a raw ``PRNGKey`` or a typed key)."""
        obs, env_state = self.env.reset(rng, self.sys)
        zero = jnp.zeros((), jnp.float32)
        return State(pipeline_state=env_state, obs=obs, reward=zero, done=zero)

    def step(self, state: State, action: jax.Array) -> State:
        """One step of the dynamics; ``done`` is termination only (no time limit here)."""
        obs, env_state, reward, terminated, _ = self.env.step_env(
            state.pipeline_state, _check_action(action), self.sys
        )
        return state.replace(
            pipeline_state=env_state,
            obs=obs,
            reward=reward.astype(jnp.float32),
            done=terminated.astype(jnp.float32),
        )

    @property
    def observation_size(self) -> int:
        return self.env.observation_size

    @property
    def action_size(self) -> int:
        """The number of discrete actions (each action is one index, not a vector)."""
        return self.env.num_actions(self.sys)

    @property
    def backend(self) -> str:
        return "robust_options"


__all__ = ["BraxEnv"]
