"""What the linear algorithms share: acting in the nominal model, and their Algorithm.

Both the online actor-critic and batch ROPI act with the ASAP policy in the *nominal*
model (the paper's section "Nominal Model": CartPole with pole half-length 0.5 m) and
learn from the resulting transitions; only how they learn differs. A
:class:`NominalStep` keeps the physical state ``s`` (so a robust backup can step every
model of the uncertainty set from it) and the step's real outcome (``next_obs`` is the
observation before auto-reset, so a truncated step is bootstrapped from the state it
reached, and ``terminated`` alone stops the bootstrap).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from robust_options.algorithm import Algorithm, Policy, memoryless
from robust_options.config import require
from robust_options.envs import EnvState
from robust_options.envs.sets import UncertaintySet
from robust_options.linear import policies
from robust_options.linear.features import partition_features


@struct.dataclass
class NominalStep:
    """One step in the nominal model (a batch of them under ``vmap`` / ``scan``)."""

    state: jax.Array  # s, the physical state the step started from
    obs: jax.Array  # observation of s
    action: jax.Array
    reward: jax.Array
    terminated: jax.Array  # a true termination: no bootstrap
    next_obs: jax.Array  # observation of s' (before auto-reset)
    done: jax.Array  # terminated or truncated: an episode ended here
    episode_return: jax.Array  # return of the episode that ended here (valid when done)


@struct.dataclass
class Actor:
    """The acting part of a runner state: environments, their observations, returns so far."""

    env_state: EnvState
    obs: jax.Array
    running_return: jax.Array


def reset_actor(env: Any, params: Any, key: jax.Array, num_envs: int) -> Actor:
    """``num_envs`` freshly reset copies of ``env`` in model ``params``."""
    obs, env_state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key, num_envs), params)
    return Actor(env_state=env_state, obs=obs, running_return=jnp.zeros(num_envs, jnp.float32))


def act(
    env: Any,
    params: Any,
    policy: policies.AsapParams,
    scale: tuple[float, ...],
    actor: Actor,
    key: jax.Array,
) -> tuple[Actor, NominalStep]:
    """One step of every environment with actions drawn from the ASAP policy."""
    num_envs = actor.obs.shape[0]
    action_keys, step_keys = jnp.split(jax.random.split(key, 2 * num_envs), 2)
    psi = jax.vmap(partition_features, in_axes=(0, None))(actor.obs, scale)
    action = jax.vmap(policies.sample_action, in_axes=(0, None, 0))(action_keys, policy, psi)
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))
    obs, env_state, reward, done, info = step(step_keys, actor.env_state, action, params)
    episode_return = actor.running_return + reward
    transition = NominalStep(
        state=actor.env_state.physics,
        obs=actor.obs,
        action=action,
        reward=reward,
        terminated=info["terminated"],
        next_obs=info["final_observation"],
        done=done,
        episode_return=episode_return,
    )
    running_return = jnp.where(done, 0.0, episode_return)
    return Actor(env_state=env_state, obs=obs, running_return=running_return), transition


def episode_metrics(transitions: NominalStep) -> dict[str, jax.Array]:
    """Mean return (NaN if none) and number of the episodes that ended within a batch of
    transitions: ``chunk_return`` and ``chunk_episodes`` for a chunk's
    (:data:`~robust_options.algorithm.METRICS`)."""
    done = transitions.done.astype(jnp.float32)
    episodes = done.sum()
    mean_return = (done * transitions.episode_return).sum() / jnp.maximum(episodes, 1.0)
    return {
        "chunk_return": jnp.where(episodes > 0, mean_return, jnp.nan),
        "chunk_episodes": episodes,
    }


def asap_policy(
    policy: policies.AsapParams, scale: tuple[float, ...], greedy: bool = False
) -> Policy:
    """A draw from the ASAP policy, or its most probable action."""

    def sample(key: jax.Array, obs: jax.Array) -> jax.Array:
        return policies.sample_action(key, policy, partition_features(obs, scale))

    def argmax(key: jax.Array, obs: jax.Array) -> jax.Array:
        del key
        return policies.greedy_action(policy, partition_features(obs, scale))

    return memoryless(argmax if greedy else sample)


def check_set(env: Any, uncertainty_set: UncertaintySet) -> None:
    """The set is one of ``env``'s models (its ``nominal`` is the model acted in)."""
    kind = type(env.default_params)
    ok = isinstance(uncertainty_set.nominal, kind)
    require(ok, "uncertainty_set", uncertainty_set, f"a set of {kind.__name__} models")


def keep_valid(valid: jax.Array, new: Any, old: Any) -> Any:
    """``new`` where ``valid`` (a step within the run), else ``old``: a step past
    ``max_steps`` (in a shorter last chunk) leaves the state unchanged."""
    return jax.tree.map(lambda n, o: jnp.where(valid, n, o), new, old)


def valid_mean(x: jax.Array, valid: jax.Array) -> jax.Array:
    """The mean of ``x`` over the steps ``valid`` marks (its leading axis, a chunk's steps).

    A whole chunk takes the plain mean: a masked sum reduces in another order, and a run
    whose chunks divide it keeps its numbers bit for bit.
    """
    mask = jnp.broadcast_to(valid.reshape(-1, *(1,) * (x.ndim - 1)), x.shape)
    masked = jnp.sum(x, where=mask, dtype=jnp.float32) / jnp.maximum(jnp.sum(mask), 1)
    return jnp.where(jnp.all(valid), jnp.mean(x), masked)


def chunk_flags(td_error_abs: jax.Array) -> dict[str, jax.Array]:
    """The flags of ``algorithm.REQUIRED_METRICS``: a non-finite TD error; never a spent budget."""
    return {"nonfinite_loss": ~jnp.isfinite(td_error_abs), "done": jnp.zeros((), bool)}


def linear_algorithm(
    config: Any,
    init: Callable[[jax.Array, Any], Any],
    run_chunk: Callable[[Any], tuple[Any, Mapping[str, jax.Array]]],
    scale: tuple[float, ...],
    env: Any,
    uncertainty_set: UncertaintySet,
) -> Algorithm:
    """A linear agent as an :class:`~robust_options.algorithm.Algorithm`: one task,
    ``env.name``, ``config.num_chunks`` chunks (``config.notes()``: what the driver prints).

    Its policy is the ASAP policy's own draw (as trained) in the state's ``policy``.
    """

    def policy(state: Any, task_index: int) -> Policy:
        del task_index  # one task
        return asap_policy(state.policy, scale)

    return Algorithm(
        config=config,
        sets={env.name: uncertainty_set},
        init=init,
        run_chunk=run_chunk,
        num_chunks=config.num_chunks,
        policy=policy,
        notes=config.notes(),
    )
