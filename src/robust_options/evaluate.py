"""Batched evaluation: returns of a policy over a grid of models x episodes.

An episode is a ``lax.while_loop`` of ``env.step_env`` (no auto-reset) that stops at
termination or at ``params.max_steps_in_episode``; ``vmap`` over episodes and over a
batched params grid turns one policy into a whole robustness sweep in one compiled call
(rejax's evaluation, with params as one more axis).

Common random numbers: episode ``e`` starts from the same initial state (and draws the
same policy keys) at every grid point and for every policy evaluated with the same
``key``, so differences between settings and between agents are not sampling noise.

A vmapped ``while_loop`` runs until its longest episode ends, every lane stepping all the
while; where episode lengths vary (Acrobot: mostly 70-200 steps, a few to the cap of
500) most of that work is on finished episodes. ``evaluate_grid(..., lanes=L)`` runs the
same episodes as a work queue instead (Gymnax-style auto-reset, with the episodes in a
fixed order): ``L`` lanes step side by side, and a lane whose episode ends starts the
next one not yet begun, so the work is about the sum of the episodes' lengths plus one
cap per lane, not the longest times their number.

``evaluate_grid(..., devices=D)`` splits that queue over ``D`` devices (on a CPU, one
per core: ``jax.config.update("jax_num_cpu_devices", D)`` before jax starts): device
``d`` runs every ``D``-th episode from ``d`` in its own lanes, with no communication
until the returns are gathered. XLA's CPU backend spreads one device's small matrix
products over its cores poorly, so the split is what puts every core to work. A
program on one of several CPU devices runs slower than on a lone device (BENCHMARKS.md,
"Audit", measures it), so ask for several only where the work is split.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec

from robust_options.algorithm import Policy, as_policy


def episode_return(
    env: Any, policy: Policy, params: Any, key: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Undiscounted return and length of one episode of ``policy`` in model ``params``."""
    policy = as_policy(policy)
    reset_key, policy_key = jax.random.split(key)
    obs, state = env.reset(reset_key, params)

    def not_finished(carry):
        return ~carry[3]

    def one_step(carry):
        obs, state, ret, _, memory = carry
        step_key = jax.random.fold_in(policy_key, state.time)
        action, memory = policy.act(step_key, obs, memory)
        obs, state, reward, terminated, truncated = env.step_env(state, action, params)
        return obs, state, ret + reward, terminated | truncated, memory

    init = (obs, state, jnp.zeros((), jnp.float32), jnp.zeros((), bool), policy.start(params))
    _, state, ret, _, _ = jax.lax.while_loop(not_finished, one_step, init)
    return ret, state.time


def evaluate_grid(
    env: Any,
    policy: Policy,
    params_grid: Any,
    key: jax.Array,
    num_episodes: int,
    *,
    lanes: int | None = None,
    devices: int = 1,
) -> tuple[jax.Array, jax.Array]:
    """Returns and lengths, each of shape ``(grid_size, num_episodes)``: the episodes of
    :func:`evaluate_episodes` with ``jax.random.split(key, num_episodes)``.

    Args:
      env: the environment.
      policy: a :class:`~robust_options.algorithm.Policy` (its ``start`` is handed each
        setting's params), or a plain ``policy(key, obs) -> action``.
      params_grid: batched params, leading axis = settings (``UncertaintySet.params``).
      key: drives initial states and policy noise, shared by every setting (CRN).
      num_episodes: episodes per setting.
      lanes: episodes stepped side by side by a work queue (see the module doc); ``None``
        (or at least ``grid_size * num_episodes``) steps them all at once. The same
        episodes either way (initial states and keys), but a batch laid out otherwise
        may round a network's Q-values otherwise: a near-tie between actions can flip,
        and chaotic dynamics (Acrobot) carry the difference into another trajectory.
      devices: the first ``devices`` of ``jax.devices()`` share the queue (see the module
        doc), its ``lanes`` split evenly among them; where the lanes hold every episode,
        the vmapped loop runs on one device, as with ``devices=1``. The same episodes,
        laid out otherwise. Arrays committed to one device go to all of them first
        (:func:`replicated`).
    """
    episode_keys = jax.random.split(key, num_episodes)
    return evaluate_episodes(env, policy, params_grid, episode_keys, lanes=lanes, devices=devices)


def evaluate_episodes(
    env: Any,
    policy: Policy,
    params_grid: Any,
    episode_keys: jax.Array,
    *,
    lanes: int | None = None,
    devices: int = 1,
) -> tuple[jax.Array, jax.Array]:
    """:func:`evaluate_grid` with its episodes given: one per key of ``episode_keys``
    (``(num_episodes,)``), at every setting, so that a caller can score a part of a
    stream and later the rest of it. Returns and lengths are ``(grid_size, num_episodes)``.
    """
    num_episodes = episode_keys.shape[0]
    settings = jax.tree.leaves(params_grid)[0].shape[0]
    total = settings * num_episodes
    if lanes is not None and lanes < 1:
        raise ValueError(f"lanes must be >= 1 or None, got {lanes}")
    check_devices(devices)
    if lanes is None or lanes >= total:
        per_episode = jax.vmap(lambda p, k: episode_return(env, policy, p, k), in_axes=(None, 0))
        return jax.vmap(per_episode, in_axes=(0, None))(params_grid, episode_keys)
    if devices > 1:
        per_device = -(-lanes // devices)
        returns, lengths = _sharded(env, policy, params_grid, episode_keys, per_device, devices)
    else:
        returns, lengths = _queued(env, policy, params_grid, episode_keys, lanes)
    return returns.reshape(settings, num_episodes), lengths.reshape(settings, num_episodes)


def check_devices(devices: int) -> None:
    """``devices`` must be a count of the devices jax has, at least 1."""
    available = jax.device_count()
    if isinstance(devices, bool) or not isinstance(devices, int) or not 1 <= devices <= available:
        raise ValueError(
            f"devices must be an integer in [1, {available}] (the devices jax has), got "
            f"{devices!r}; for more CPU devices, jax.config.update('jax_num_cpu_devices', n) "
            "before jax's first computation"
        )


def replicated(devices: int) -> jax.sharding.NamedSharding:
    """Every array whole on each of the first ``devices`` devices: where arrays committed to
    one device (restored, or computed there) go before ``evaluate_grid(..., devices=)``."""
    return jax.sharding.NamedSharding(_mesh(devices), PartitionSpec())


def _mesh(devices: int) -> jax.sharding.Mesh:
    return jax.sharding.Mesh(np.asarray(jax.devices()[:devices]), ("queue",))


def _sharded(
    env: Any, policy: Policy, params_grid: Any, episode_keys: jax.Array, lanes: int, devices: int
) -> tuple[jax.Array, jax.Array]:
    """:func:`_queued` split over ``devices`` devices, device ``d`` running episodes
    ``d, d + devices, ...`` in ``lanes`` lanes; flat results in episode order."""

    def one_device(params_grid: Any, episode_keys: jax.Array) -> tuple[jax.Array, jax.Array]:
        part = jax.lax.axis_index("queue")
        out = _queued(env, policy, params_grid, episode_keys, lanes, part, devices)
        return jax.tree.map(lambda x: x[None], out)

    # check_vma=False: the queue's carry starts replicated and varies by device after a
    # step, which the check would refuse; each device's output is its own by design.
    whole = PartitionSpec()  # every device gets all the params and keys
    parts = jax.shard_map(
        one_device,
        mesh=_mesh(devices),
        in_specs=(whole, whole),
        out_specs=PartitionSpec("queue"),
        check_vma=False,
    )(params_grid, episode_keys)
    settings = jax.tree.leaves(params_grid)[0].shape[0]
    total = settings * episode_keys.shape[0]
    # Row d holds episodes d, d + devices, ...: column-major order is episode order.
    return tuple(x.T.reshape(-1)[:total] for x in parts)


def _queued(
    env: Any,
    policy: Policy,
    params_grid: Any,
    episode_keys: jax.Array,
    lanes: int,
    part: int | jax.Array = 0,
    parts: int = 1,
) -> tuple[jax.Array, jax.Array]:
    """Episode ``i = setting * num_episodes + e`` (setting-major) for every
    ``i = part + parts * j``, run in the order of ``j`` by ``lanes`` lanes that each take
    the next episode not yet begun when theirs ends; results by ``j``, ``ceil(episodes /
    parts)`` of them (the last is zero where ``part + parts * j`` is past the episodes)."""
    num_episodes = episode_keys.shape[0]
    settings = jax.tree.leaves(params_grid)[0].shape[0]
    episodes = settings * num_episodes
    total = -(-episodes // parts)  # queue positions j
    valid = (episodes - part + parts - 1) // parts  # those that are episodes
    lanes = min(lanes, total)
    policy = as_policy(policy)

    def episode_of(item: jax.Array) -> jax.Array:
        return jnp.minimum(part + parts * item, episodes - 1)

    def params_of(item: jax.Array) -> Any:
        return jax.tree.map(lambda x: x[episode_of(item) // num_episodes], params_grid)

    def keys_of(item: jax.Array) -> tuple[jax.Array, jax.Array]:  # (reset, policy)
        return jax.random.split(episode_keys[episode_of(item) % num_episodes])

    def begin(item: jax.Array) -> tuple[jax.Array, Any, Any]:
        params = params_of(item)
        return (*env.reset(keys_of(item)[0], params), policy.start(params))

    def step(item: jax.Array, obs: jax.Array, state: Any, memory: Any) -> tuple:
        params = params_of(item)
        step_key = jax.random.fold_in(keys_of(item)[1], state.time)
        action, memory = policy.act(step_key, obs, memory)
        return (*env.step_env(state, action, params), memory)

    def not_finished(carry: tuple) -> jax.Array:
        return jnp.any(carry[0] < valid)

    def one_step(carry: tuple) -> tuple:
        item, obs, state, memory, ret, following, returns, lengths = carry
        obs, state, reward, terminated, truncated, memory = jax.vmap(step)(item, obs, state, memory)
        ret = ret + reward
        ended = (terminated | truncated) & (item < valid)
        slot = jnp.where(ended, item, total)  # out of range: dropped
        returns = returns.at[slot].set(ret, mode="drop")
        lengths = lengths.at[slot].set(state.time, mode="drop")
        # Each lane whose episode ended takes the next one not yet begun, in lane order.
        item = jnp.where(ended, following + jnp.cumsum(ended) - 1, item)
        following = following + jnp.sum(ended)

        def restart(new: jax.Array, old: jax.Array) -> jax.Array:
            return jnp.where(ended.reshape(ended.shape + (1,) * (old.ndim - 1)), new, old)

        fresh = jax.vmap(begin)(jnp.minimum(item, total - 1))
        obs, state, memory = jax.tree.map(restart, fresh, (obs, state, memory))
        return item, obs, state, memory, jnp.where(ended, 0.0, ret), following, returns, lengths

    item = jnp.arange(lanes)
    obs, state, memory = jax.vmap(begin)(item)
    zeros = jnp.zeros(lanes, jnp.float32)
    results = (jnp.zeros(total, jnp.float32), jnp.zeros(total, jnp.int32))
    init = (item, obs, state, memory, zeros, jnp.asarray(lanes), *results)
    out = jax.lax.while_loop(not_finished, one_step, init)
    return out[6], out[7]
