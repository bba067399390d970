"""The worst-case operator sigma: a ``vmap`` over an uncertainty set, then a ``min``.

Robust MDPs (Iyengar 2005; Nilim and El Ghaoui 2005) let nature choose the transition
model ``p`` from an uncertainty set ``P``. For the finite sets of deterministic models
used here, the robust backup of a transition ``(s, a)`` is

    sigma(s, a) = min_{p in P} [ r_p + gamma * (1 - terminated_p) * V(s'_p) ],
    s'_p = transition(s, a, p),

the robust TD target of the paper (eq. 1, after Tamar, Mannor and Xu 2014). The linear
critic uses ``V(s') = phi(s')^T w``; RO-DQN uses ``V(s') = max_a' Q_target(obs(s'), a')``.
Both call :func:`robust_target`; only ``next_value`` differs.

``reduce="mean"`` gives the soft-robust target (the average over the set, Derman et al.
2018), a baseline reviewers of robust RL ask for.

Over wide sets the per-``(s, a)`` min is (s,a)-rectangular and can be too pessimistic:
nature may switch model at every step. Softer reductions of the same per-model backups
(last axis = models), each with a strength that may be traced:

* :func:`cvar`: the mean of the worst ``ceil(alpha K)`` backups (``alpha = 1/K``: the min;
  1: the mean), the conditional value at risk over models (Chow et al. 2015);
* :func:`contaminated`: ``(1 - eps) y_nominal + eps min_p y_p``, the epsilon-contamination
  set (Wang and Zou, NeurIPS 2021);
* :func:`chosen_by`: the backup of the model another estimate finds worst (a double
  estimator: a min over noisy estimates is biased low, as a max is biased high).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import jax
import jax.numpy as jnp

Reduce = Literal["min", "mean"]
REDUCTIONS: dict[str, Callable[..., jax.Array]] = {"min": jnp.min, "mean": jnp.mean}


def cvar(backups: jax.Array, alpha: float | jax.Array) -> jax.Array:
    """The mean of the worst ``ceil(alpha K)`` of ``K`` backups (last axis), ``0 < alpha <= 1``.

    ``alpha K`` is rounded up with a 1e-4 tolerance, so ``alpha = 1/K`` in float32 keeps one
    backup (the min) and ``alpha = 1`` all of them (the mean).
    """
    k = backups.shape[-1]
    n = jnp.clip(jnp.ceil(alpha * k - 1e-4), 1, k)
    worst_first = jnp.sort(backups, axis=-1)
    kept = jnp.arange(k) < n
    return jnp.sum(jnp.where(kept, worst_first, 0.0), axis=-1) / n


def contaminated(nominal: jax.Array, backups: jax.Array, eps: float | jax.Array) -> jax.Array:
    """``(1 - eps) nominal + eps min(backups)`` (last axis = models), ``0 <= eps <= 1``."""
    return (1.0 - eps) * nominal + eps * jnp.min(backups, axis=-1)


def chosen_by(chooser: jax.Array, backups: jax.Array) -> jax.Array:
    """``backups`` at the model where ``chooser`` is smallest (last axis = models)."""
    worst = jnp.argmin(chooser, axis=-1)
    return jnp.take_along_axis(backups, worst[..., None], axis=-1)[..., 0]


def model_outcomes(
    env: Any,
    s: jax.Array,
    a: jax.Array,
    models: Any,
    observed: tuple[jax.Array, jax.Array] | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(s'_p, r_p, terminated_p)`` of one transition ``(s, a)`` in every model ``p``.

    Args:
      env: an environment (its ``transition``, ``is_terminal`` and ``reward``).
      s: one physical state; ``a``: one action.
      models: batched params, leading axis = models (``UncertaintySet.params``).
      observed: ``(reward, terminated)`` of the nominal transition, to use the nominal
        reward and termination in every model instead of each model's own.
    """

    def outcome(params: Any) -> tuple[jax.Array, jax.Array, jax.Array]:
        s_next = env.transition(s, a, params)
        if observed is None:
            terminated = env.is_terminal(s_next, params)
            return s_next, env.reward(s_next, terminated, params), terminated
        reward, terminated = observed
        return s_next, reward, terminated

    return jax.vmap(outcome)(models)


def backup(
    reward: jax.Array, terminated: jax.Array, next_value: jax.Array, gamma: float | jax.Array
) -> jax.Array:
    """``r + gamma (1 - terminated) V(s')``, elementwise."""
    return reward + gamma * (1.0 - terminated.astype(jnp.float32)) * next_value


def per_model_backups(
    env: Any,
    s: jax.Array,
    a: jax.Array,
    models: Any,
    next_value: Callable[[jax.Array, Any], jax.Array],
    gamma: float | jax.Array,
    observed: tuple[jax.Array, jax.Array] | None = None,
) -> jax.Array:
    """``r_p + gamma (1 - terminated_p) V(s'_p)`` for every model ``p`` (leading axis).

    ``next_value(s_next, params)`` is the bootstrap value of a next state; the other
    arguments are :func:`model_outcomes`'.
    """
    s_next, reward, terminated = model_outcomes(env, s, a, models, observed)
    return backup(reward, terminated, jax.vmap(next_value)(s_next, models), gamma)


def robust_target(
    env: Any,
    s: jax.Array,
    a: jax.Array,
    models: Any,
    next_value: Callable[[jax.Array, Any], jax.Array],
    gamma: float | jax.Array,
    reduce: Reduce = "min",
    observed: tuple[jax.Array, jax.Array] | None = None,
) -> jax.Array:
    """sigma(s, a): the worst case (``"min"``) or the average (``"mean"``) over models.

    See :func:`per_model_backups` for the arguments; vmap this over a batch of
    transitions.
    """
    backups = per_model_backups(env, s, a, models, next_value, gamma, observed)
    return REDUCTIONS[reduce](backups, axis=0)
