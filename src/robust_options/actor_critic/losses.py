"""The actor-critic's targets and losses as free functions of arrays (time axis first).

* :func:`gae`: generalised advantage estimation (Schulman et al. 2016, eq. 16) over given
  one-step backups, so that the nominal and the robust critic share it;
* :func:`robust_backups`: deep ROPI's backup, the paper's robust TD error (eq. 1) with the
  critic's value: ``sigma(s, a) = reduce_p [r_p + gamma (1 - terminated_p) V(s'_p)]`` over
  every model ``p`` of the set, from the same physical ``(s, a)``
  (:func:`robust_options.robust.per_model_backups`);
* :func:`epopt_mask`: EPOpt's worst-``epsilon`` share of episodes (Rajeswaran et al. 2017);
* :func:`ppo_loss`: the clipped surrogate, clipped value loss and entropy bonus
  (Schulman et al. 2017, eq. 9), as masked means.

Truncation is not termination: a backup bootstraps through a time limit (from the
observation it reached, before the reset) and never through a termination; GAE's
recursion stops at both, as an episode boundary.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from robust_options import robust


def gae(
    backups: jax.Array, values: jax.Array, done: jax.Array, gamma: jax.Array, lam: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Advantages and value targets ``(T, ...)`` from one-step ``backups`` ``y_t``.

    ``delta_t = y_t - V(s_t)``; ``A_t = delta_t + gamma lambda (1 - done_t) A_{t+1}``;
    the value target is ``A_t + V(s_t)``. ``done_t``: the episode ended at step ``t``
    (terminated or truncated), so the next row starts another one.
    """
    deltas = backups - values

    def back(next_adv: jax.Array, row: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
        delta, d = row
        adv = delta + gamma * lam * (1.0 - d) * next_adv
        return adv, adv

    _, adv = jax.lax.scan(
        back, jnp.zeros_like(deltas[0]), (deltas, done.astype(deltas.dtype)), reverse=True
    )
    return adv, adv + values


def robust_backups(
    env: Any,
    s: jax.Array,
    a: jax.Array,
    models: Any,
    value_of: Callable[[jax.Array, Any], jax.Array],
    gamma: jax.Array,
    reduction: str,
    strength: jax.Array | None,
    nominal: jax.Array,
    reward_scale: jax.Array,
) -> jax.Array:
    """The robust one-step backup of every transition (leading axes of ``s``, ``a``).

    ``value_of(s_next, params)``: the critic's value of a next physical state in a model.
    ``nominal``: each transition's own backup, the contamination reduction's nominal term.
    """

    def one(s: jax.Array, a: jax.Array, nominal: jax.Array) -> jax.Array:
        s_next, reward, terminated = robust.model_outcomes(env, s, a, models)
        y = robust.backup(
            reward_scale * reward, terminated, jax.vmap(value_of)(s_next, models), gamma
        )
        if reduction == "contamination":
            y = jnp.concatenate([y, nominal[None]])
        return robust.reduce_models(y, reduction, strength)

    flat = lambda x, n: x.reshape(-1, *x.shape[n:])
    lead = nominal.ndim
    out = jax.vmap(one)(flat(s, lead), flat(a, lead), nominal.reshape(-1))
    return out.reshape(nominal.shape)


def episode_scores(
    rewards: jax.Array,
    done: jax.Array,
    return_before: jax.Array,
    bootstrap: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """Each transition's episode return and whether the row closes its episode in the batch.

    ``rewards``, ``done``: ``(T, N)``; ``return_before``: ``(N,)``, each environment's
    return so far at the rollout's start; ``bootstrap``: ``(N,)``, the critic's value where
    an episode still running at the rollout's end stands, added to its return so far (the
    episode's estimated return).
    """

    def forward(ret: jax.Array, row: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
        r, d = row
        ret = ret + r
        return jnp.where(d, 0.0, ret), ret

    _, so_far = jax.lax.scan(forward, return_before, (rewards, done))

    def backward(score: jax.Array, row: tuple[jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array]:
        ret, d = row
        score = jnp.where(d, ret, score)
        return score, score

    end = so_far[-1] + jnp.where(done[-1], 0.0, bootstrap)
    _, scores = jax.lax.scan(backward, end, (so_far, done), reverse=True)
    closes = jnp.asarray(done).at[-1].set(True)
    return scores, closes


def epopt_mask(scores: jax.Array, closes: jax.Array, epsilon: jax.Array) -> jax.Array:
    """Transitions whose episode is among the worst ``epsilon`` share of the batch's
    episodes by return (each episode counted once, at the row that closes it)."""
    counted = jnp.where(closes, scores, jnp.nan)
    threshold = jnp.nanquantile(counted, epsilon, method="lower")  # at least one episode
    return scores <= threshold


def masked_mean(x: jax.Array, mask: jax.Array) -> jax.Array:
    return jnp.sum(jnp.where(mask, x, 0.0)) / jnp.maximum(jnp.sum(mask), 1)


def ppo_loss(
    logp: jax.Array,
    old_logp: jax.Array,
    advantages: jax.Array,
    values: jax.Array,
    old_values: jax.Array,
    targets: jax.Array,
    ent: jax.Array,
    mask: jax.Array,
    clip_eps: jax.Array,
    vf_coef: jax.Array,
    ent_coef: jax.Array,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """PPO's loss: ``-min(rho A, clip(rho) A) + vf_coef L_V - ent_coef H``.

    The policy terms are means over ``mask`` (EPOpt's kept episodes; all else), with the
    advantages normalised over it; the value loss, the larger of the plain and the clipped
    squared error (PPO2), is over every transition.
    """
    mean = masked_mean(advantages, mask)
    std = jnp.sqrt(masked_mean((advantages - mean) ** 2, mask))
    adv = (advantages - mean) / (std + 1e-8)
    ratio = jnp.exp(logp - old_logp)
    surrogate = jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - clip_eps, 1 + clip_eps) * adv)
    policy_loss = -masked_mean(surrogate, mask)
    clipped = old_values + jnp.clip(values - old_values, -clip_eps, clip_eps)
    value_loss = 0.5 * jnp.mean(jnp.maximum((values - targets) ** 2, (clipped - targets) ** 2))
    entropy = masked_mean(ent, mask)
    loss = policy_loss + vf_coef * value_loss - ent_coef * entropy
    return loss, {"policy_loss": policy_loss, "value_loss": value_loss, "entropy": entropy}
