"""Search members: one config x seed trained and evaluated, vmapped and sharded.

:func:`member_fn` trains one config x seed (an
:class:`~robust_options.algorithm.Algorithm`'s ``train`` with its traced hyperparameters) and
evaluates the greedy policy of every task on its nominal model and on an evaluation grid
of models (``evaluate_grid``, common random numbers for every member). ``vmap`` over
members, then ``jit``; with several devices the member axis is sharded over a 1-D mesh
(:func:`shard`), so one call spreads over every device of every host.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from robust_options.algorithm import Algorithm
from robust_options.envs import sets
from robust_options.evaluate import evaluate_grid

AXIS = "members"  # the config x seed axis: the vmap axis name and the mesh axis


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """The objective's grids: per task, field -> values (the product grid), and episodes."""

    grids: Mapping[str, Mapping[str, Sequence[float]]]
    episodes: int
    seed: int


def settings_of(algorithm: Algorithm, task: str, evaluation: Evaluation) -> Any:
    """``task``'s nominal model followed by its evaluation grid, one batched pytree."""
    nominal = algorithm.sets[task].nominal
    axes = evaluation.grids[task]
    grid = sets.grid(nominal, **{k: [float(x) for x in v] for k, v in axes.items()})
    return jax.tree.map(
        lambda n, g: jnp.concatenate([jnp.asarray(n)[None], jnp.asarray(g)]), nominal, grid.params
    )


def member_fn(algorithm: Algorithm, evaluation: Evaluation) -> Callable[[jax.Array, Any], dict]:
    """``member(key_data, hyperparams) -> {task: returns (1 + settings, episodes), ...}``.

    Trains one run and evaluates its greedy policy per task on the nominal model (row 0)
    and every grid setting; ``diverged`` flags a non-finite loss during training. To be
    vmapped with ``axis_name=AXIS`` (:func:`vectorised`), the axis ``algorithm`` was built
    with (the Q-learners' conds then share their predicates over the members).
    """
    settings = [settings_of(algorithm, task, evaluation) for task in algorithm.tasks]

    def member(key_data: jax.Array, hp: Any) -> dict[str, jax.Array]:
        state, metrics = algorithm.train(jax.random.wrap_key_data(key_data), hp)
        key = jax.random.key(evaluation.seed)
        out = {"diverged": jnp.any(metrics["nonfinite_loss"])}
        for k, (task, env) in enumerate(zip(algorithm.tasks, algorithm.envs, strict=True)):
            policy = algorithm.policy(state, k)
            out[task] = evaluate_grid(env, policy, settings[k], key, evaluation.episodes)[0]
        return out

    return member


def vectorised(member: Callable) -> Callable:
    """``member`` over a leading member axis, jitted: one compiled call for every member."""
    return jax.jit(jax.vmap(member, axis_name=AXIS))


def shard(tree: Any, devices: Sequence[jax.Device]) -> Any:
    """``tree`` placed with its leading (member) axis split over a 1-D mesh of ``devices``."""
    mesh = Mesh(np.asarray(devices), (AXIS,))
    return jax.device_put(tree, NamedSharding(mesh, PartitionSpec(AXIS)))


def to_host(tree: Any) -> Any:
    """Numpy copies of a (possibly sharded, possibly multi-host) result."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(tree, tiled=True)
    return jax.tree.map(np.asarray, tree)


def padded(n: int, multiple: int) -> int:
    """``n`` rounded up to a multiple of ``multiple``."""
    return -(-n // multiple) * multiple


def run_members(
    member: Callable,
    keys: np.ndarray,
    hps: Any,
    devices: Sequence[jax.Device] | None = None,
    compiled: Callable | None = None,
) -> dict[str, np.ndarray]:
    """Every member (leading axis of ``keys`` and ``hps``) in one call, on host.

    With ``devices``, the members are padded (repeating the last) to a multiple of the
    device count and sharded over them; the padding is dropped from the result.
    ``compiled`` reuses ``vectorised(member)`` across calls.
    """
    n = len(keys)
    fn = compiled or vectorised(member)
    inputs = (keys, hps)
    if devices is not None and len(devices) > 1:
        idx = np.minimum(np.arange(padded(n, len(devices))), n - 1)
        inputs = shard(jax.tree.map(lambda x: np.asarray(x)[idx], inputs), devices)
    return jax.tree.map(lambda x: x[:n], to_host(fn(*inputs)))
