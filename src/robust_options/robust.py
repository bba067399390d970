"""The worst-case operator sigma: a ``vmap`` over an uncertainty set, then a ``min``.

Robust MDPs (Iyengar 2005; Nilim and El Ghaoui 2005) let nature choose the transition
model ``p`` from an uncertainty set ``P``. For the finite sets of deterministic models
used here, the robust backup of a transition ``(s, a)`` is

    sigma(s, a) = min_{p in P} [ r_p + gamma * (1 - terminated_p) * V(s'_p) ],
    s'_p = transition(s, a, p),

the robust TD target of the paper (eq. 1, after Tamar, Mannor and Xu 2014). The linear
critic uses ``V(s') = phi(s')^T w``; RO-DQN uses ``V(s') = max_a' Q_target(obs(s'), a')``.
The linear family calls :func:`robust_target`; the deep one batches the same pieces
(:func:`model_outcomes`, :func:`backup`) over a replay batch, one network pass for every
model. Both reduce the per-model backups through one registry, :data:`REDUCTIONS`
(:func:`reduce_models`).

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

A continuous set, a box ``lo <= p <= hi`` over some fields, cannot be enumerated: its
inner minimum is searched by :func:`box_inner_min`, projected gradient descent on the
backup through the dynamics (``jax.grad`` with respect to the params), from the box's
vertices and a few more starts (:func:`box_starts`).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import Any, Literal, get_args

import jax
import jax.numpy as jnp
import numpy as np

Reduction = Literal["min", "mean", "cvar", "contamination"]
# ``cvar``'s ``alpha K`` is rounded up with this tolerance, so that ``alpha = 1/K`` in float32
# keeps exactly one backup (the min) and ``alpha = 1`` all of them (the mean).
CVAR_ROUNDING = 1e-4


def cvar(backups: jax.Array, alpha: float | jax.Array) -> jax.Array:
    """The mean of the worst ``ceil(alpha K)`` of ``K`` backups (last axis), ``0 < alpha <= 1``
    (``ceil`` up to :data:`CVAR_ROUNDING`)."""
    k = backups.shape[-1]
    n = jnp.clip(jnp.ceil(alpha * k - CVAR_ROUNDING), 1, k)
    worst_first = jnp.sort(backups, axis=-1)
    kept = jnp.arange(k) < n
    return jnp.sum(jnp.where(kept, worst_first, 0.0), axis=-1) / n


def contaminated(nominal: jax.Array, backups: jax.Array, eps: float | jax.Array) -> jax.Array:
    """``(1 - eps) nominal + eps min(backups)`` (last axis = models), ``0 <= eps <= 1``."""
    return (1.0 - eps) * nominal + eps * jnp.min(backups, axis=-1)


# The reductions of per-model backups (last axis = models) that both families use, by name.
# Each takes ``(backups, strength)``: cvar's ``alpha``, contamination's ``eps`` (its last
# model is the nominal one); min and mean take none. A new reduction is one entry here.
REDUCTIONS: dict[str, Callable[[jax.Array, Any], jax.Array]] = {
    "min": lambda backups, _: jnp.min(backups, axis=-1),
    "mean": lambda backups, _: jnp.mean(backups, axis=-1),
    "cvar": cvar,
    "contamination": lambda backups, eps: contaminated(backups[..., -1], backups[..., :-1], eps),
}
assert set(REDUCTIONS) == set(get_args(Reduction))


def reduce_models(
    backups: jax.Array, reduction: Reduction, strength: float | jax.Array | None = None
) -> jax.Array:
    """The per-model ``backups`` (last axis = models) reduced by :data:`REDUCTIONS`'
    ``reduction`` at ``strength`` (cvar's ``alpha``, contamination's ``eps``)."""
    if reduction not in REDUCTIONS:
        raise ValueError(f"reduction must be one of {sorted(REDUCTIONS)}, got {reduction!r}")
    if reduction in ("cvar", "contamination") and strength is None:
        raise ValueError(f"the {reduction!r} reduction needs a strength, got None")
    return REDUCTIONS[reduction](backups, strength)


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
    reduce: Reduction = "min",
    observed: tuple[jax.Array, jax.Array] | None = None,
    strength: float | jax.Array | None = None,
) -> jax.Array:
    """sigma(s, a): the per-model backups reduced by ``reduce`` (:data:`REDUCTIONS`): the
    worst case (``"min"``), the average (``"mean"``), ``"cvar"`` or ``"contamination"`` (at
    ``strength``; contamination's nominal model is the last of ``models``).

    See :func:`per_model_backups` for the other arguments; vmap this over a batch of
    transitions.
    """
    backups = per_model_backups(env, s, a, models, next_value, gamma, observed)
    return reduce_models(backups, reduce, strength)


# ---- continuous sets: the inner minimum over a box --------------------------------------
def box_starts(
    num_fields: int, random_starts: int = 4, max_vertices: int = 16, seed: int = 0
) -> np.ndarray:
    """Starting points of :func:`box_inner_min` in the box's unit coordinates.

    Rows of ``(S, num_fields)`` in ``[0, 1]``: the box's ``2^d`` vertices (when
    ``2^d > max_vertices``, ``max_vertices`` distinct ones drawn with ``seed``), its
    centre, and ``random_starts`` uniform points drawn with ``seed``. The vertices make
    the search never worse than the vertex set's min; the centre and the random points
    reach minima inside the box, and regions (a termination switching on) whose boundary
    the gradient cannot see.
    """
    if num_fields < 1:
        raise ValueError(f"a box needs at least one field, got num_fields={num_fields}")
    if random_starts < 0:
        raise ValueError(f"random_starts must be >= 0, got {random_starts}")
    if max_vertices < 1:
        raise ValueError(f"max_vertices must be >= 1, got {max_vertices}")
    rng = np.random.default_rng(seed)
    if 2**num_fields <= max_vertices:
        corners = np.array(list(itertools.product((0.0, 1.0), repeat=num_fields)))
    else:
        codes: set[tuple[float, ...]] = set()
        while len(codes) < max_vertices:
            codes.add(tuple(rng.integers(0, 2, num_fields).astype(float)))
        corners = np.array(sorted(codes))
    centre = np.full((1, num_fields), 0.5)
    inside = rng.uniform(size=(random_starts, num_fields))
    return np.concatenate([corners, centre, inside]).astype(np.float32)


# The signed steps of box_inner_min in unit coordinates, as fractions of each field's width;
# they decay geometrically from the first to the last. The first moves a quarter of the
# box: far enough to leave a vertex's neighbourhood in one step, not so far as to cross
# the box. The last places the minimum to a thousandth of the width.
FIRST_STEP = 0.25
LAST_STEP = 1e-3


def box_inner_min(
    env: Any,
    s: jax.Array,
    a: jax.Array,
    box: Any,
    next_value: Callable[[jax.Array, Any], jax.Array],
    gamma: float | jax.Array,
    starts: jax.Array,
    steps: int = 16,
    observed: tuple[jax.Array, jax.Array] | None = None,
    first_step: float = FIRST_STEP,
    last_step: float = LAST_STEP,
) -> tuple[jax.Array, jax.Array]:
    """sigma(s, a) over a box of models: ``min_{p in box} r_p + gamma (1 - d_p) V(s'_p)``.

    Projected gradient descent through the dynamics, in the box's unit coordinates
    ``u in [0, 1]^d`` (``p = lo + u (hi - lo)``, ``box.at_unit(u)``, so a step is a
    fraction of each field's width whatever its unit). From each of ``starts``
    (:func:`box_starts`), ``steps`` trial points ``u' = clip(u - eta_t sign(d backup /
    d u), 0, 1)``, ``eta_t`` decaying geometrically from ``first_step`` to ``last_step``
    (:data:`FIRST_STEP`, :data:`LAST_STEP`); a trial is kept if it lowers the
    backup (the signed step is blind to the backup's scale, which follows the value
    function's; Madry et al. 2018's projected gradient attack takes the same step).

    The backup is piecewise smooth: the termination ``d_p`` can switch inside the box
    (its gradient is zero), and a lower backup across the switch says nothing about the
    piece the descent is in. So a descent keeps to its start's piece (a trial whose
    termination differs is not kept, and the next, shorter step is tried): it stops at
    the piece's boundary rather than in the flat piece beyond. Every trial still counts
    as a candidate, and the starts cover the pieces that hold one.

    The result is the lowest of each descent's best trial and of the starts, evaluated
    again without the gradient (as :func:`robust_target` evaluates a backup): never
    above the min over ``starts`` (the vertices', with :func:`box_starts`), and a box of
    one point gives :func:`robust_target`'s value.

    Args:
      env, s, a, next_value, gamma, observed: as :func:`per_model_backups`'
        (``next_value(s_next, params)``).
      box: the set, anything with ``at_unit(u)``: the params at unit coordinates
        ``u`` (``(n, d)`` -> a batch of ``n``), traceable (``envs.boxes.Box``).
      starts: ``(S, d)`` starting points in unit coordinates.
      steps: descent steps per start (static).

    Returns:
      ``(min backup, its point u in unit coordinates)``; vmap over transitions.
    """

    def outcome(u: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The backup at ``u`` and its termination (the piece ``u`` lies in)."""
        model = box.at_unit(u[None])  # a set of one model
        s_next, reward, terminated = model_outcomes(env, s, a, model, observed)
        value = backup(reward, terminated, jax.vmap(next_value)(s_next, model), gamma)
        return value[0], terminated[0]

    value_and_grad = jax.value_and_grad(outcome, has_aux=True)
    ratio = (last_step / first_step) ** (1.0 / max(steps - 1, 1))
    decay = first_step * ratio ** jnp.arange(steps, dtype=jnp.float32)
    etas = jnp.concatenate([jnp.zeros((1,), jnp.float32), decay])  # the first trial: u0

    def descend(u0: jax.Array) -> jax.Array:
        def step(carry, eta):
            u, value, grad, piece, best, best_u = carry
            trial = jnp.clip(u - eta * jnp.sign(grad), 0.0, 1.0)
            (trial_value, trial_piece), trial_grad = value_and_grad(trial)
            first = jnp.isinf(value)
            kept = (trial_value < value) & ((trial_piece == piece) | first)
            keep = lambda new, old: jnp.where(kept, new, old)
            lower = trial_value < best
            best, best_u = jnp.where(lower, trial_value, best), jnp.where(lower, trial, best_u)
            carry = (keep(trial, u), keep(trial_value, value), keep(trial_grad, grad))
            return (*carry, keep(trial_piece, piece), best, best_u), None

        inf, no = jnp.float32(jnp.inf), jnp.bool_(False)
        init = (u0, inf, jnp.zeros_like(u0), no, inf, u0)
        return jax.lax.scan(step, init, etas)[0][-1]

    starts = jnp.asarray(starts, jnp.float32)
    points = jnp.concatenate([jax.vmap(descend)(starts), starts])
    values = jax.vmap(lambda u: outcome(u)[0])(points)
    best = jnp.argmin(values)
    return values[best], points[best]
