"""Which model each environment acts in, for every family: the nature.

A task's :class:`Nature` is static (its kind, the held set, the box its uniform draws come
from, its environments); its :class:`NatureState` holds, per environment, the model acted
in (an index into the held set, or :data:`DRAWN` with the box point's unit coordinates,
and the model's params), per held model the recent mean return the ``"worst"`` kind reads,
and the in-training adversary's found set. Every family ends an episode the same way
(:func:`end_episodes`): its return is recorded, a model is drawn, and the environment
resets in that model.

Kinds (an algorithm's switches' ``nature``):

- ``"nominal"``: the set's nominal model (the Q-learners' per-step adversary too, which
  swaps models inside a step);
- ``"uniform"``: drawn at every reset, uniformly from the held set, or uniformly in the
  box a set of held points stands for (domain randomisation);
- ``"worst"``: with probability ``worst_model_rate`` the held model of lowest recent mean
  return (or, once the adversary has found some, a uniform draw from its found set), else
  as ``"uniform"`` (the episode-static adversary of ``dr-worst``);
- ``"fixed"``: the held model ``acting_model`` (an oracle of one model).

Every draw takes its own key, ``fold_in(key, KEYS[name])``, so adding a draw changes no
other.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from robust_options.envs.boxes import Box, box_of
from robust_options.envs.sets import UncertaintySet

KINDS = ("nominal", "uniform", "worst", "fixed")
# The keys of a draw and of a reset, by name (see the module doc).
KEYS = {"held": 0, "unit": 1, "tie": 2, "share": 3, "found": 4, "draw": 5, "reset": 6}
# The index of an environment acting at a box point or a found model, not a held one: its
# episodes are credited to no held model.
DRAWN = -1


def named_key(key: jax.Array, name: str) -> jax.Array:
    """``key``'s key for the draw ``name`` (:data:`KEYS`)."""
    return jax.random.fold_in(key, KEYS[name])


@dataclasses.dataclass(frozen=True)
class Nature:
    """One task's nature: its kind, the held set and the box of its draws.

    Attributes:
      kind: one of :data:`KINDS`.
      models: the held set; its ``nominal`` is the ``"nominal"`` kind's model.
      num_envs: the task's environments.
      box: the box uniform draws come from (the ``"uniform"`` and ``"worst"`` kinds over a
        set of held points, :func:`~robust_options.envs.boxes.box_of`); ``None`` else.
      found: rows of the adversary's found set (0: no adversary).
    """

    kind: str
    models: UncertaintySet
    num_envs: int
    box: Box | None = None
    found: int = 0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"nature kind must be one of {KINDS}, got {self.kind!r}")

    @classmethod
    def of(cls, kind: str, models: UncertaintySet, num_envs: int, found: int = 0) -> Nature:
        """The nature of ``kind`` over ``models``; its draws over the box they stand for."""
        box = box_of(models) if kind in ("uniform", "worst") else None
        return cls(kind, models, num_envs, box, found if box is not None else 0)

    @property
    def dims(self) -> int:
        """Unit coordinates of a box draw (0 without a box)."""
        return 0 if self.box is None else self.box.dims


@struct.dataclass
class NatureState:
    """What a task's nature knows; a pytree of arrays (it checkpoints and vmaps).

    Attributes:
      index: ``(n,)`` each environment's held model, or :data:`DRAWN`.
      unit: ``(n, dims)`` its box point's unit coordinates, where :data:`DRAWN`.
      params: ``(n, ...)`` the params each environment acts in.
      model_return: ``(K,)`` recent mean return of each held model (:func:`record`).
      model_episodes: ``(K,)`` its finished episodes.
      found_unit: ``(found, dims)`` the adversary's found models, unit coordinates.
      found_count: ``()`` how many it holds.
    """

    index: jax.Array
    unit: jax.Array
    params: Any
    model_return: jax.Array
    model_episodes: jax.Array
    found_unit: jax.Array
    found_count: jax.Array


def _pick(tree: Any, index: jax.Array) -> Any:
    return jax.tree.map(lambda x: x[index], tree)


def _rows(mask: jax.Array, x: jax.Array) -> jax.Array:
    return mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim))


def where_rows(mask: jax.Array, new: Any, old: Any) -> Any:
    """``new`` in the leading rows where ``mask`` holds, else ``old``."""
    return jax.tree.map(lambda a, b: jnp.where(_rows(mask, a), a, b), new, old)


def worst_model(mean_return: jax.Array, episodes: jax.Array, key: jax.Array) -> jax.Array:
    """The held model of lowest recent mean return; unvisited ones count as worst; ties
    broken uniformly at random (``key``)."""
    score = jnp.where(episodes > 0, mean_return, -jnp.inf)
    order = jax.random.permutation(key, score.shape[0])
    return order[jnp.argmin(score[order])]


def draw(nature: Nature, state: NatureState, key: jax.Array, hp: Any) -> NatureState:
    """``state`` with a fresh model for every environment, by ``nature``'s kind.

    ``hp`` holds the traced ``worst_model_rate`` (``"worst"``) or ``acting_model``
    (``"fixed"``); the others read nothing of it.
    """
    n, held = nature.num_envs, nature.models
    unit = jnp.zeros((n, nature.dims), jnp.float32)
    if nature.kind == "nominal":
        params = jax.tree.map(lambda x: jnp.broadcast_to(x, (n, *jnp.shape(x))), held.nominal)
        return state.replace(index=jnp.full((n,), DRAWN, jnp.int32), unit=unit, params=params)
    if nature.kind == "fixed":
        index = jnp.full((n,), hp.acting_model.astype(jnp.int32))
        return state.replace(index=index, unit=unit, params=_pick(held.params, index))
    if nature.box is None:
        index = jax.random.randint(named_key(key, "held"), (n,), 0, len(held))
    else:
        index = jnp.full((n,), DRAWN, jnp.int32)
        unit = jax.random.uniform(named_key(key, "unit"), (n, nature.dims))
    if nature.kind == "worst":
        share = jax.random.uniform(named_key(key, "share"), (n,)) < hp.worst_model_rate
        worst = worst_model(state.model_return, state.model_episodes, named_key(key, "tie"))
        found = share & (state.found_count > 0)
        row = jax.random.randint(named_key(key, "found"), (n,), 0, state.found_count.clip(1))
        index = jnp.where(found, DRAWN, jnp.where(share, worst, index))
        if nature.found:
            unit = where_rows(found, state.found_unit[row], unit)
    params = _pick(held.params, jnp.maximum(index, 0))
    if nature.box is not None:
        params = where_rows(index == DRAWN, nature.box.at_unit(unit), params)
    return state.replace(index=index, unit=unit, params=params)


def start(nature: Nature, key: jax.Array, hp: Any) -> NatureState:
    """A fresh nature: nothing known of any model, none found, every environment's first draw."""
    k, n = len(nature.models), nature.num_envs
    empty = NatureState(
        index=jnp.zeros((n,), jnp.int32),
        unit=jnp.zeros((n, nature.dims), jnp.float32),
        params=None,
        model_return=jnp.zeros((k,), jnp.float32),
        model_episodes=jnp.zeros((k,), jnp.int32),
        found_unit=jnp.zeros((nature.found, nature.dims), jnp.float32),
        found_count=jnp.zeros((), jnp.int32),
    )
    return draw(nature, empty, key, hp)


def record_returns(
    mean_return: jax.Array,
    episodes: jax.Array,
    model: jax.Array,
    ret: jax.Array,
    finished: jax.Array,
    window: int,
) -> tuple[jax.Array, jax.Array]:
    """Each held model's recent mean return after the episodes that just finished.

    ``mean_return``, ``episodes``: ``(K,)``; ``model``, ``ret``, ``finished``: ``(n,)``, the
    held model each environment acted in (:data:`DRAWN`: none), its return, whether it
    finished. The mean is exact over a model's first ``window`` episodes, then an
    exponential average of rate ``1 / window`` (episodes finishing together count as
    their mean, weighted by their number).
    """
    hits = jax.nn.one_hot(model, mean_return.shape[0]) * finished[:, None]  # DRAWN: no hit
    count = jnp.sum(hits, axis=0)
    batch_mean = jnp.sum(hits * ret[:, None], axis=0) / jnp.maximum(count, 1.0)
    episodes = episodes + count.astype(episodes.dtype)
    rate = jnp.minimum(count / jnp.maximum(jnp.minimum(episodes, window), 1), 1.0)
    return mean_return + rate * (batch_mean - mean_return), episodes


def end_episodes(
    nature: Nature,
    state: NatureState,
    env: Any,
    env_state: Any,
    obs: jax.Array | None,
    ret: jax.Array,
    finished: jax.Array,
    key: jax.Array,
    hp: Any,
    window: int,
) -> tuple[NatureState, Any, jax.Array | None]:
    """The finished environments' episodes ended: each return recorded against its held
    model, a model drawn, and the environment reset in it (the draw first, then the reset).

    Returns the nature, the environments' states and observations (the others as given;
    no observations where ``obs`` is ``None``).
    """
    model_return, model_episodes = record_returns(
        state.model_return, state.model_episodes, state.index, ret, finished, window
    )
    recorded = state.replace(model_return=model_return, model_episodes=model_episodes)
    drawn = draw(nature, recorded, named_key(key, "draw"), hp)
    state = recorded.replace(
        index=jnp.where(finished, drawn.index, state.index),
        unit=where_rows(finished, drawn.unit, state.unit),
        params=where_rows(finished, drawn.params, state.params),
    )
    keys = jax.random.split(named_key(key, "reset"), nature.num_envs)
    reset_obs, reset_state = jax.vmap(env.reset)(keys, drawn.params)
    env_state = where_rows(finished, reset_state, env_state)
    return state, env_state, None if obs is None else where_rows(finished, reset_obs, obs)


def start_task(
    nature: Nature, env: Any, key: jax.Array, hp: Any
) -> tuple[NatureState, jax.Array, Any]:
    """A task's first models and its environments reset in them: ``(nature state, obs,
    env states)``; the same for every family given the same ``key``."""
    state = start(nature, named_key(key, "draw"), hp)
    keys = jax.random.split(named_key(key, "reset"), nature.num_envs)
    obs, env_state = jax.vmap(env.reset)(keys, state.params)
    return state, obs, env_state


def push_returns(
    ring: jax.Array, count: jax.Array, ret: jax.Array, finished: jax.Array
) -> jax.Array:
    """The ring of the last episodes' returns (``(window,)``, ``count`` pushed so far) with
    the finished ones of ``ret`` (``(n,)``) pushed, in environment order; of more than
    ``window`` finishing at once, the last ``window``."""
    window = ring.shape[0]
    order = jnp.cumsum(finished)  # 1, 2, ... over the finished ones
    kept = finished & (order[-1] - order < window)
    slots = (count + order - 1) % window
    return ring.at[jnp.where(kept, slots, window)].set(ret, mode="drop")


def recent_mean(ring: jax.Array, count: jax.Array) -> jax.Array:
    """Mean of the ring's last ``min(count, window)`` returns (NaN before the first)."""
    window = ring.shape[0]
    filled = jnp.minimum(count, window)
    kept = jnp.arange(window) < filled
    return jnp.where(filled > 0, jnp.sum(jnp.where(kept, ring, 0.0)) / filled, jnp.nan)
