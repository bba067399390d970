"""TD targets and the TD loss of the deep agents, as free functions of arrays.

For a replayed transition ``(s, a, r, terminated, s')`` of one task:

* nominal (DQN, Option-DQN): ``y = r + gamma (1 - terminated) V(s')``;
* robust (RO-DQN; the paper's section "Non-linear ROPI: RO-DQN", after Shashua and
  Mannor 2017): ``y = min_p [ r_p + gamma (1 - terminated_p) V(s'_p) ]`` with
  ``s'_p = transition(s, a, p)`` over the task's uncertainty set, each model's own reward
  and termination (or the observed ones); ``mean`` for soft-robust (Derman et al. 2018).

Both bootstrap through truncation (a time limit) and never through termination.
``V(s') = max_a' Q_target(s', a')``, or with double DQN (van Hasselt et al. 2016)
``Q_target(s', argmax_a' Q_online(s', a'))``. The outcomes in every model and their
reductions are :mod:`robust_options.robust`'s, the operator both families share; the
agent's :class:`~robust_options.deep.update.TDLearner` puts these pieces together. Over a
box (a continuous set) the robust ``min`` is searched, not enumerated
(:func:`box_min_targets`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax

from robust_options import robust
from robust_options.deep.replay import Transition


def greedy_value(q_target: jax.Array, q_online: jax.Array | None = None) -> jax.Array:
    """``max_a' Q_target(s', a')``, or the double estimator when ``q_online`` is given.

    With double DQN the online network picks the action and the target network values
    it, so one network's overestimated action is not also the value bootstrapped from.
    """
    if q_online is None:
        return jnp.max(q_target, axis=-1)
    greedy = jnp.argmax(q_online, axis=-1)
    return jnp.take_along_axis(q_target, greedy[..., None], axis=-1)[..., 0]


def set_outcomes(
    env: Any, batch: Transition, models: Any, observed: tuple | None = None
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(s'_p, r_p, terminated_p)`` of every stored ``(s, a)`` in every model, ``(B, K, ...)``."""
    outcomes = jax.vmap(robust.model_outcomes, in_axes=(None, 0, 0, None, 0))
    return outcomes(env, batch.state, batch.action, models, observed)


def drawn_outcomes(
    env: Any, batch: Transition, chosen: Any, observed: tuple | None = None
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(s'_w, r_w, terminated_w)`` of each stored ``(s, a)`` in its own model ``chosen[b]``
    (params with a leading batch axis), ``(B, ...)``."""
    one = jax.tree.map(lambda x: x[:, None], chosen)  # a set of one model per transition
    outcome = jax.vmap(robust.model_outcomes, in_axes=(None, 0, 0, 0, 0))
    s_next, reward, terminated = outcome(env, batch.state, batch.action, one, observed)
    return s_next[:, 0], reward[:, 0], terminated[:, 0]


def box_min_targets(
    env: Any,
    batch: Transition,
    box: Any,
    next_value: Callable[[jax.Array, Any], jax.Array],
    gamma: jax.Array,
    starts: jax.Array,
    steps: int,
    observed: tuple | None = None,
) -> jax.Array:
    """The robust target over a box of models (an ``envs.uncertainty.Box``) of every stored
    ``(s, a)``, ``(B,)``: ``min_{p in box} r_p + gamma (1 - terminated_p) V(s'_p)`` by
    :func:`robust_options.robust.box_inner_min` from ``starts`` (unit coordinates).

    ``observed``: the batch's ``(reward, terminated)``, for the nominal reward and
    termination in every model.
    """
    lows, highs = (jnp.asarray(b, jnp.float32) for b in (box.lows, box.highs))

    def one(s: jax.Array, a: jax.Array, seen: tuple | None) -> jax.Array:
        args = (box.nominal, box.fields, lows, highs, next_value, gamma, starts, steps, seen)
        return robust.box_inner_min(env, s, a, *args)[0]

    return jax.vmap(one)(batch.state, batch.action, observed)


def worst_by(
    outcome: tuple[jax.Array, jax.Array, jax.Array], q: jax.Array, gamma: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """The double estimator's choice: per transition, the outcome ``(obs, r, terminated)``
    (leaves ``(B, K, ...)``) of the model whose backup under ``q`` (the online network's
    Q-values there) is lowest, and ``q`` at it; leaves ``(B, ...)``.

    The target network then values only the chosen outcomes (one row per transition), so
    the double estimator costs one online pass over every model, not two target passes.
    """
    obs, reward, terminated = outcome
    by_q = robust.backup(reward, terminated, greedy_value(q), gamma)
    worst = jnp.argmin(by_q, axis=-1)[:, None, None]
    pick = lambda x: jnp.take_along_axis(x, worst, axis=1)[:, 0]
    r, d = (robust.chosen_by(by_q, x) for x in (reward, terminated))
    return pick(obs), r, d, pick(q)


def bounded(target: jax.Array, reward_per_step: float, gamma: jax.Array) -> jax.Array:
    """``target`` clipped to the values a return can take: between 0 and
    ``reward_per_step / (1 - gamma)`` (a task's :class:`~robust_options.envs.TaskSpec`).

    A Q-value outside that range is an estimation error; clipping the target stops
    bootstrapped errors from compounding (values at models never acted in are learnt from
    one-step backups alone).
    """
    ceiling = reward_per_step / (1.0 - gamma)
    return jnp.clip(target, jnp.minimum(0.0, ceiling), jnp.maximum(0.0, ceiling))


def q_of_actions(q: jax.Array, actions: jax.Array) -> jax.Array:
    """``Q(s, a)`` of the taken actions, read with a one-hot product.

    Not a gather: its gradient (a scatter) costs more than the rest of the backward pass
    on CPU.
    """
    return jnp.sum(q * jax.nn.one_hot(actions, q.shape[-1], dtype=q.dtype), axis=-1)


def huber_td_loss(
    q: jax.Array, actions: jax.Array, target: jax.Array, delta: jax.Array
) -> jax.Array:
    """Mean Huber loss between ``Q(s, a)`` and the (constant) target ``y``."""
    return optax.huber_loss(q_of_actions(q, actions), target, delta=delta).mean()
