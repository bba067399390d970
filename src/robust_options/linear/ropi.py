"""Batch ROPI (the paper's Algorithm 1): RPVI to its fixed point, then a robust policy gradient.

Each iteration:

1. **Trajectories** ``tau ~ (pi_theta, p_nominal)``: ``num_envs x rollout_steps`` steps of
   the ASAP policy in the nominal model (Algorithm 1, line 3).
2. **Policy evaluation by RPVI** (Tamar, Mannor and Xu 2014; line 4), iterated to its
   fixed point:

       w <- (Phi^T D Phi)^{-1} (Phi^T D r + gamma Phi^T D sigma_pi(Phi w)),

   estimated from the samples: ``Phi`` the coarse features of the visited states, ``D``
   the empirical distribution (weight ``1/n`` per sample), and the robust backup of
   sample ``(s_i, a_i)``, ``r + gamma sigma_pi(Phi w)``, is
   :func:`robust_options.robust.robust_target` (each model stepped from ``s_i``).
3. **Policy improvement by the robust policy gradient** (Lemmas 1 and 2; line 5): the
   compatible critic ``f_w(x, a) = w_c^T grad log pi(x, a)`` is fitted by least squares
   to the robust advantage ``Q(x, a) - V(x)`` (the baseline keeps it unbiased), then

       theta <- theta + alpha sum_x d(x) sum_a grad pi(x, a) f_w(x, a).

The sampled ``d`` is the on-policy distribution in the nominal model, as Algorithm 1
collects it; Lemma 1's gradient uses the robust state distribution ``d_hat``.
:func:`robust_policy_gradient` takes the state weights as an argument, so the tests
check it with ``d_hat`` against finite differences of the robust objective.

**Convergence.** On one-hot (aggregating) features ``Pi T^pi`` is a sup-norm contraction
with modulus ``gamma``, so RPVI always converges. For general features the guarantee
needs Tamar et al.'s Assumption 2, which a finite set of deterministic models may break.
:func:`rpvi` reports its residual and an empirical contraction ratio, warns (a
:class:`RpviWarning`) when it stops without converging, and then returns NaN rather
than the diverged iterate; ROPI keeps its previous critic and policy for that iteration
and counts the failure in its metrics.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.flatten_util import ravel_pytree

from robust_options import envs
from robust_options.algorithm import Algorithm
from robust_options.config import field, is_int, is_real, require
from robust_options.envs.sets import UncertaintySet
from robust_options.linear import policies
from robust_options.linear.features import (
    CARTPOLE_HIGHS,
    CARTPOLE_LOWS,
    CoarseFeatures,
    partition_features,
)
from robust_options.linear.model_set import SetFields, check_set_fields
from robust_options.linear.rollout import (
    Actor,
    NominalStep,
    act,
    check_set,
    chunk_flags,
    episode_metrics,
    keep_valid,
    linear_algorithm,
    reset_actor,
    valid_mean,
)
from robust_options.linear.validation import check_run_length, validate_common
from robust_options.robust import robust_target


class RpviWarning(RuntimeWarning):
    """RPVI stopped without reaching its fixed point (it may not contract)."""


@struct.dataclass
class RpviDiagnostics:
    """How an RPVI solve went.

    Attributes:
      iterations: projected robust Bellman iterations run.
      residual: ``||w_k - w_{k-1}||_inf`` at the last iteration.
      contraction: ratio of the last two residuals, an estimate of the modulus of
        ``Pi T^pi`` (``>= 1``: it does not contract here). Near a float32 tolerance,
        roundoff in the residuals can put it slightly above ``gamma``.
      converged: the residual fell below ``tol * max(1, ||w||_inf)``.
    """

    iterations: jax.Array
    residual: jax.Array
    contraction: jax.Array
    converged: jax.Array


def projection(phi: jax.Array, weights: jax.Array, ridge: float) -> jax.Array:
    """``(Phi^T D Phi + ridge I)^{-1} Phi^T D``, the ``D``-weighted projection onto ``span(Phi)``.

    ``ridge`` keeps the solve defined when some feature is never visited (its weight
    then stays at zero).
    """
    gram = phi.T @ (weights[:, None] * phi) + ridge * jnp.eye(phi.shape[1], dtype=phi.dtype)
    return jnp.linalg.solve(gram, phi.T * weights[None, :])


def _warn_unless_converged(diagnostics: RpviDiagnostics) -> None:
    converged = np.asarray(diagnostics.converged)
    if not converged.all():
        bad = ~converged
        warnings.warn(
            f"RPVI stopped without converging ({int(bad.sum())} of {converged.size} solves; "
            f"residual {np.asarray(diagnostics.residual)[bad].max():.3g}, contraction ratio "
            f"{np.asarray(diagnostics.contraction)[bad].max():.3g}): the projected robust "
            "Bellman operator need not contract for these features and models (Tamar et al. "
            "2014, Assumption 2). Its value is returned as NaN.",
            RpviWarning,
            stacklevel=2,
        )


def rpvi(
    project: jax.Array,
    backup: Callable[[jax.Array], jax.Array],
    w0: jax.Array,
    max_iters: int,
    tol: float,
    report: jax.Array | bool = True,
) -> tuple[jax.Array, RpviDiagnostics]:
    """Robust projected value iteration ``w <- project @ backup(w)`` to its fixed point.

    Args:
      project: ``(Phi^T D Phi)^{-1} Phi^T D`` (:func:`projection`), shape ``(d, n)``.
      backup: ``w -> r + gamma sigma_pi(Phi w)`` at the ``n`` samples.
      w0: starting point (warm-start with the previous policy's critic).
      max_iters: give up after this many iterations.
      tol: stop when ``||w_k - w_{k-1}||_inf <= tol * max(1, ||w_k||_inf)``.
      report: warn if it does not converge (false: a solve whose result is discarded,
        an iteration past the run).

    Returns:
      The fixed point, or NaNs if it was not reached (a :class:`RpviWarning` is
      raised on the host then), and the :class:`RpviDiagnostics`.
    """
    inf = jnp.asarray(jnp.inf, w0.dtype)

    def small(w: jax.Array, residual: jax.Array) -> jax.Array:
        return residual <= tol * jnp.maximum(1.0, jnp.max(jnp.abs(w)))

    def running(carry: tuple) -> jax.Array:
        k, w, residual, _ = carry
        return (k < max_iters) & ~small(w, residual) & jnp.all(jnp.isfinite(w))

    def iterate(carry: tuple) -> tuple:
        k, w, residual, _ = carry
        w_next = project @ backup(w)
        return k + 1, w_next, jnp.max(jnp.abs(w_next - w)), residual

    init = (jnp.zeros((), jnp.int32), w0, inf, inf)
    k, w, residual, previous = jax.lax.while_loop(running, iterate, init)
    converged = small(w, residual) & jnp.all(jnp.isfinite(w))
    diagnostics = RpviDiagnostics(
        iterations=k,
        residual=residual,
        contraction=jnp.where(jnp.isfinite(previous), residual / previous, 0.0),
        converged=converged,
    )
    quiet = converged | jnp.logical_not(report)
    jax.debug.callback(_warn_unless_converged, diagnostics.replace(converged=quiet))
    return jnp.where(converged, w, jnp.nan), diagnostics


def compatible_features(policy: policies.AsapParams, psi: jax.Array, a: jax.Array) -> jax.Array:
    """``grad log pi(a | x)`` flattened: the compatible features of Lemma 2."""
    return ravel_pytree(policies.grad_log_prob(policy, psi, a))[0]


def fit_compatible(
    scores: jax.Array, weights: jax.Array, targets: jax.Array, ridge: float
) -> jax.Array:
    """``w_c``: weighted least squares of ``targets`` on compatible features (Lemma 2).

    Minimises ``sum_j weights_j (targets_j - scores_j^T w_c)^2 + ridge' ||w_c||^2``, the
    mean squared error of Lemma 2 with the weights of each ``(x, a)`` row. The Fisher
    matrix ``scores^T D scores`` is singular (softmax logits are shift-invariant), so the
    ridge is relative, ``ridge' = ridge * trace / m``, and the solve stays well posed.
    """
    fisher = scores.T @ (weights[:, None] * scores)
    m = fisher.shape[0]
    damping = ridge * jnp.trace(fisher) / m + jnp.finfo(fisher.dtype).tiny
    return jnp.linalg.solve(
        fisher + damping * jnp.eye(m, dtype=fisher.dtype), scores.T @ (weights * targets)
    )


def robust_policy_gradient(
    policy: policies.AsapParams, psi: jax.Array, weights: jax.Array, q: jax.Array
) -> policies.AsapParams:
    """``sum_x d(x) sum_a grad pi(a | x) q(x, a)``: Lemma 1 (``q = Q``) or Lemma 2 (``q = f_w``).

    Args:
      policy: the ASAP policy.
      psi: ``(n, psi_dim)`` partition features of the states ``x``.
      weights: ``(n,)`` state weights ``d(x)`` (the robust state distribution ``d_hat``
        for Lemma 1's exact gradient).
      q: ``(n, num_actions)`` action values (or any baseline-shifted version of them).
    """
    num_actions = q.shape[1]

    def per_state(psi_x: jax.Array, q_x: jax.Array) -> policies.AsapParams:
        pi = policies.action_probs(policy, psi_x)
        scores = jax.vmap(policies.grad_log_prob, in_axes=(None, None, 0))(
            policy, psi_x, jnp.arange(num_actions)
        )
        return jax.tree.map(lambda g: jnp.tensordot(pi * q_x, g, 1), scores)

    per = jax.vmap(per_state)(psi, q)
    return jax.tree.map(lambda g: jnp.tensordot(weights, g, 1), per)


@dataclasses.dataclass(frozen=True)
class RopiConfig(SetFields):
    """Batch ROPI (Algorithm 1); validated on construction (the set's fields:
    :class:`~robust_options.linear.model_set.SetFields`).

    Step counts are env steps summed over the ``num_envs`` environments, as in every
    family: an iteration samples ``num_envs * rollout_steps`` of them
    (:attr:`steps_per_iteration`), a run is ``max_steps // steps_per_iteration``
    iterations (at least one), a chunk ``chunk_steps // steps_per_iteration`` of them (at
    least one, at most the run; the last chunk may be shorter).
    """

    num_hyperplanes: int = field(1, help="ASAP option hyperplanes K (0: the limited policy)")
    robust: bool = field(
        True,
        help="RPVI backs up the worst case over the uncertainty set; else the nominal model "
        "alone (projected value iteration, the non-robust baseline)",
    )
    gamma: float = field(0.99, help="discount")
    actor_lr: float = field(3.0, help="constant policy step size alpha", traced=True)
    num_envs: int = field(16, help="environments sampled in parallel each iteration")
    rollout_steps: int = field(200, help="steps of each environment sampled each iteration")
    max_steps: int = field(
        320_000,
        help="env steps: the length of a run, summed over the num_envs environments (the "
        "whole iterations of num_envs * rollout_steps within it)",
    )
    chunk_steps: int = field(
        32_000,
        help="env steps between checkpoints, summed over the environments: the whole "
        "iterations within it, at least one (the last chunk may be shorter)",
    )
    rpvi_max_iters: int = field(5000, help="RPVI gives up (fails) after this many iterations")
    rpvi_tol: float = field(
        1e-5, help="RPVI stops at ||w_k - w_{k-1}||_inf <= tol * max(1, ||w_k||_inf)"
    )
    ridge: float = field(
        1e-3,
        help="regularisation of the critic's projection (absolute) and of the compatible fit "
        "(relative to the Fisher matrix's mean eigenvalue)",
    )
    init_scale: float = field(0.1, help="standard deviation of the initial policy parameters")
    bins: tuple[int, ...] = field(
        (1, 1, 8, 5), help="bins per state dimension of the critic's coarse features phi"
    )
    bin_lows: tuple[float, ...] = field(CARTPOLE_LOWS, help="lower end of each binned range")
    bin_highs: tuple[float, ...] = field(CARTPOLE_HIGHS, help="upper end of each binned range")
    partition_scale: tuple[float, ...] = field(
        CARTPOLE_HIGHS, help="per-dimension scale of the option features psi(x) = [x / scale, 1]"
    )

    def __post_init__(self) -> None:
        validate_common(self)
        check_set_fields(self, self.robust)
        for name in ("num_envs", "rollout_steps", "rpvi_max_iters"):
            value = getattr(self, name)
            require(is_int(value) and value >= 1, name, value, "an integer >= 1")
        check_run_length(self, self.steps_per_iteration, "iteration (num_envs * rollout_steps)")
        require(is_real(self.rpvi_tol) and self.rpvi_tol > 0, "rpvi_tol", self.rpvi_tol, "> 0")
        require(is_real(self.ridge) and self.ridge > 0, "ridge", self.ridge, "> 0")

    @property
    def steps_per_iteration(self) -> int:
        """Env steps sampled in one iteration: ``num_envs * rollout_steps``."""
        return self.num_envs * self.rollout_steps

    @property
    def num_iterations(self) -> int:
        """Iterations in a run: the whole ones within ``max_steps``."""
        return self.max_steps // self.steps_per_iteration

    @property
    def chunk_iterations(self) -> int:
        """Iterations per chunk but maybe the last: ``chunk_steps``' worth, at least one,
        at most the run."""
        return min(max(1, self.chunk_steps // self.steps_per_iteration), self.num_iterations)

    @property
    def chunk_length(self) -> int:
        """Env steps per chunk but maybe the last."""
        return self.chunk_iterations * self.steps_per_iteration

    @property
    def num_chunks(self) -> int:
        """Chunks in a run, a checkpoint after each; the last may hold fewer iterations
        (the others are masked)."""
        return -(-self.num_iterations // self.chunk_iterations)

    def notes(self) -> tuple[str, ...]:
        """What the driver prints before training: the steps actually run, and the chunks,
        where they differ from ``max_steps`` and ``chunk_steps``."""
        steps = self.num_iterations * self.steps_per_iteration
        last = self.num_iterations - (self.num_chunks - 1) * self.chunk_iterations
        whole = self.chunk_length == min(self.chunk_steps, self.max_steps)
        if steps == self.max_steps and last == self.chunk_iterations and whole:
            return ()
        run = f" ({steps} of max_steps {self.max_steps})" if steps != self.max_steps else ""
        shorter = f", the last of {last}" if last != self.chunk_iterations else ""
        return (
            f"{self.num_iterations} iterations of {self.steps_per_iteration} env steps{run}, "
            f"in {self.num_chunks} chunks of {self.chunk_iterations}{shorter}",
        )

    @property
    def features(self) -> CoarseFeatures:
        """The critic's features ``phi``."""
        return CoarseFeatures(self.bins, self.bin_lows, self.bin_highs)


@struct.dataclass
class RopiState:
    """Everything a ROPI run carries between chunks (a pytree)."""

    policy: policies.AsapParams
    critic: jax.Array  # the last RPVI fixed point, warm start of the next solve
    actor: Actor
    hyperparams: Any  # the traced step size (hyperparams_class(RopiConfig))
    key: jax.Array
    env_steps: jax.Array


def make_ropi(
    config: RopiConfig, uncertainty_set: UncertaintySet, env: Any | None = None
) -> Algorithm:
    """Batch ROPI as an :class:`~robust_options.algorithm.Algorithm`.

    Args:
      config: the algorithm.
      uncertainty_set: the models of the robust backup; its ``nominal`` is the model
        trajectories are sampled in, and the non-robust backup's one model.
      env: the environment (default CartPole).

    Metrics per chunk (:data:`~robust_options.algorithm.METRICS`): ``chunk_return`` (mean
    over the episodes that ended in the chunk), ``chunk_episodes``, ``td_error_abs``
    (mean ``|r + gamma sigma(Phi w) - phi^T w|`` at the fixed point), ``value`` (mean
    ``V(s)``), ``rpvi_iterations`` (mean), ``rpvi_residual`` and ``rpvi_contraction``
    (max), ``rpvi_failures`` (iterations whose RPVI did not converge), ``grad_norm``
    (mean norm of the robust policy gradient), ``env_steps`` and the flags
    ``nonfinite_loss`` and ``done``. They are over the chunk's iterations within the run:
    in a shorter last chunk, the iterations past ``max_steps`` are masked (they leave the
    state unchanged, count in no metric, and warn of no RPVI failure).
    """
    env = envs.make("CartPole") if env is None else env
    check_set(env, uncertainty_set)
    nominal = uncertainty_set.nominal
    if config.robust:
        models = uncertainty_set.params
    else:
        models = jax.tree.map(lambda x: jnp.asarray(x)[None], nominal)
    features, scale = config.features, config.partition_scale
    num_actions = env.num_actions(nominal)
    batch = config.steps_per_iteration
    run_steps = config.num_iterations * batch

    def init(key: jax.Array, hp: Any) -> RopiState:
        policy_key, env_key, run_key = jax.random.split(key, 3)
        policy = policies.init_params(
            policy_key, config.num_hyperplanes, len(scale) + 1, num_actions, config.init_scale
        )
        return RopiState(
            policy=policy,
            critic=jnp.zeros(features.size, jnp.float32),
            actor=reset_actor(env, nominal, env_key, config.num_envs),
            hyperparams=hp,
            key=run_key,
            env_steps=jnp.zeros((), jnp.int32),
        )

    def collect(state: RopiState, key: jax.Array) -> tuple[Actor, NominalStep]:
        def step(actor: Actor, step_key: jax.Array) -> tuple[Actor, NominalStep]:
            return act(env, nominal, state.policy, scale, actor, step_key)

        actor, transitions = jax.lax.scan(
            step, state.actor, jax.random.split(key, config.rollout_steps)
        )
        return actor, jax.tree.map(lambda x: x.reshape(batch, *x.shape[2:]), transitions)

    def robust_backups(critic: jax.Array, t: NominalStep) -> jax.Array:
        value = lambda s_next, params: features(env.observation(s_next, params)) @ critic
        target = lambda s, a: robust_target(env, s, a, models, value, config.gamma)
        return jax.vmap(target)(t.state, t.action)

    def iteration(state: RopiState, _: Any) -> tuple[RopiState, dict[str, jax.Array]]:
        valid = state.env_steps < run_steps
        key, rollout_key = jax.random.split(state.key)
        actor, t = collect(state, rollout_key)
        phi = jax.vmap(features)(t.obs)
        weights = jnp.full(batch, 1.0 / batch, jnp.float32)
        critic, diagnostics = rpvi(
            projection(phi, weights, config.ridge),
            lambda w: robust_backups(w, t),
            state.critic,
            config.rpvi_max_iters,
            config.rpvi_tol,
            report=valid,
        )
        ok = diagnostics.converged
        critic = jnp.where(ok, critic, state.critic)
        advantage = robust_backups(critic, t) - phi @ critic
        psi = jax.vmap(partition_features, in_axes=(0, None))(t.obs, scale)
        scores = jax.vmap(compatible_features, in_axes=(None, 0, 0))(state.policy, psi, t.action)
        w_c = fit_compatible(scores, weights, advantage, config.ridge)
        all_scores = jax.vmap(
            jax.vmap(compatible_features, in_axes=(None, None, 0)), in_axes=(None, 0, None)
        )(state.policy, psi, jnp.arange(num_actions))
        gradient = robust_policy_gradient(state.policy, psi, weights, all_scores @ w_c)
        step = jnp.where(ok, state.hyperparams.actor_lr, 0.0)
        policy = jax.tree.map(lambda p, g: p + step * g, state.policy, gradient)
        new_state = state.replace(
            policy=policy,
            critic=critic,
            actor=actor,
            key=key,
            env_steps=state.env_steps + batch,
        )
        metrics = {
            **episode_metrics(t),
            "td_error_abs": jnp.abs(advantage).mean(),
            "value": (phi @ critic).mean(),
            "rpvi_iterations": diagnostics.iterations,
            "rpvi_residual": diagnostics.residual,
            "rpvi_contraction": diagnostics.contraction,
            "rpvi_failed": ~ok,
            "grad_norm": jnp.linalg.norm(ravel_pytree(gradient)[0]),
            "valid": valid,
        }
        return keep_valid(valid, new_state, state), metrics

    def run_chunk(state: RopiState) -> tuple[RopiState, dict[str, jax.Array]]:
        state, m = jax.lax.scan(iteration, state, length=config.chunk_iterations)
        valid = m["valid"]
        returns = jnp.where(valid, m["chunk_return"], jnp.nan)
        episodes = jnp.where(valid, m["chunk_episodes"], 0.0)
        total = episodes.sum()
        highest = lambda x: jnp.where(valid, x, -jnp.inf).max()
        td_error_abs = valid_mean(m["td_error_abs"], valid)
        metrics = {
            "chunk_return": jnp.nansum(returns * episodes) / jnp.where(total > 0, total, jnp.nan),
            "chunk_episodes": total,
            "td_error_abs": td_error_abs,
            "value": valid_mean(m["value"], valid),
            "rpvi_iterations": valid_mean(m["rpvi_iterations"], valid),
            "rpvi_residual": highest(m["rpvi_residual"]),
            "rpvi_contraction": highest(m["rpvi_contraction"]),
            "rpvi_failures": (m["rpvi_failed"] & valid).sum(),
            "grad_norm": valid_mean(m["grad_norm"], valid),
            "env_steps": state.env_steps,
            **chunk_flags(td_error_abs),
        }
        return state, metrics

    return linear_algorithm(config, init, run_chunk, scale, env, uncertainty_set)
