"""TD targets and the TD loss of the deep agents, as free functions of arrays.

For a replayed transition ``(s, a, r, terminated, s')`` of one task:

* nominal (DQN, Option-DQN): ``y = r + gamma (1 - terminated) V(s')``;
* robust (RO-DQN; the paper's section "Non-linear ROPI: RO-DQN", after Shashua and
  Mannor 2017): ``y = min_p [ r_p + gamma (1 - terminated_p) V(s'_p) ]`` with
  ``s'_p = transition(s, a, p)`` over the task's uncertainty set, each model's own reward
  and termination (or the observed ones); ``mean`` for soft-robust (Derman et al. 2018).

Both bootstrap through truncation (a time limit) and never through termination.
``V(s') = max_a' Q_target(s', a')``, or with double DQN (van Hasselt et al. 2016)
``Q_target(s', argmax_a' Q_online(s', a'))``. The robust reduction is
:func:`robust_options.robust.robust_target`, the operator both families share.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax

from robust_options.deep.replay import Transition
from robust_options.robust import robust_target

# ``value_fn(s_next, params) -> V(s')``: the bootstrap value of physical next states
# (batched or not) in model ``params``.
ValueFn = Callable[[jax.Array, Any], jax.Array]


def greedy_value(q_target: jax.Array, q_online: jax.Array | None = None) -> jax.Array:
    """``max_a' Q_target(s', a')``, or the double estimator when ``q_online`` is given.

    With double DQN the online network picks the action and the target network values
    it, so one network's overestimated action is not also the value bootstrapped from.
    """
    if q_online is None:
        return jnp.max(q_target, axis=-1)
    greedy = jnp.argmax(q_online, axis=-1)
    return jnp.take_along_axis(q_target, greedy[..., None], axis=-1)[..., 0]


def nominal_target(
    batch: Transition, value_fn: ValueFn, nominal: Any, gamma: jax.Array
) -> jax.Array:
    """``r + gamma (1 - terminated) V(s')`` of every stored transition of ``batch``."""
    bootstrap = value_fn(batch.next_state, nominal)
    alive = 1.0 - batch.terminated.astype(jnp.float32)
    return batch.reward + gamma * alive * bootstrap


def model_target(
    batch: Transition,
    env: Any,
    models: Any,
    value_fn: ValueFn,
    gamma: jax.Array,
    reduce: str,
    observed_outcome: bool = False,
) -> jax.Array:
    """The ``reduce`` (``"min"``, ``"mean"``) over ``models`` of each transition's backups.

    Every model steps the stored physical state; ``observed_outcome`` uses the stored
    reward and termination in every model's backup instead of each model's own.
    """
    observed = (batch.reward, batch.terminated) if observed_outcome else None

    def one(s: jax.Array, a: jax.Array, outcome: Any) -> jax.Array:
        return robust_target(env, s, a, models, value_fn, gamma, reduce, outcome)

    return jax.vmap(one)(batch.state, batch.action, observed)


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
