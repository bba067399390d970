"""Online (robust) actor-critic with coarse features and ASAP options: the paper's linear agents.

The paper's linear CartPole experiment (section "Linear ROPI: ASAP") is an online
variation of ROPI: at every step in the nominal model,

    delta = r + gamma * V(s') - V(s),                                  (TD error)
    delta = r + gamma * min_{p in P} V(s'_p) - V(s),  s'_p = transition(s, a, p)
                                                     (robust TD error, eq. 1 of the paper)
    w     <- w + alpha_critic * delta * phi(s),                   V(s) = phi(s)^T w,
    theta <- theta + alpha_actor * delta * grad log pi(a | s),

with constant step sizes, ``phi`` the coarse binary features and ``pi`` the ASAP policy.
The robust TD error is :func:`robust_options.robust.robust_target` (each model's own
reward and termination), so a model in which the pole falls stops its own bootstrap.
A non-robust target bootstraps from the observed ``s'`` unless the step *terminated*: a
time-limit truncation is bootstrapped.

The three agents of the paper differ by two switches of one code path (:data:`AGENTS`):

* ``misspecified``: ``num_hyperplanes=0``, the limited state-independent policy;
* ``asap``: one option hyperplane (two options), TD error;
* ``robust-asap``: one option hyperplane, robust TD error over the uncertainty set.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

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


@dataclasses.dataclass(frozen=True)
class ActorCriticConfig(SetFields):
    """Online (robust) actor-critic; validated on construction (the set's fields:
    :class:`~robust_options.linear.model_set.SetFields`).

    Step counts are env steps summed over the ``num_envs`` environments, as in every
    family: an update steps each environment once (``num_envs`` env steps), a run is
    ``max_steps // num_envs`` updates, a chunk ``chunk_steps // num_envs`` of them (both
    multiples of ``num_envs``; the last chunk may be shorter).
    """

    num_hyperplanes: int = field(
        1, help="ASAP option hyperplanes K (2^K options); 0: the limited policy (misspecified)"
    )
    robust: bool = field(False, help="the critic learns from the robust TD error (eq. 1)")
    gamma: float = field(0.99, help="discount")
    actor_lr: float = field(0.05, help="constant policy step size", traced=True)
    critic_lr: float = field(0.2, help="constant critic step size", traced=True)
    num_envs: int = field(
        1, help="environments stepped in parallel, their updates averaged (1: one online stream)"
    )
    max_steps: int = field(
        200_000,
        help="env steps: the length of a run, summed over the num_envs environments (an "
        "update steps each once)",
    )
    chunk_steps: int = field(
        20_000,
        help="env steps between checkpoints, summed over the environments (the last chunk "
        "may be shorter)",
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
        require(is_real(self.critic_lr) and self.critic_lr > 0, "critic_lr", self.critic_lr, "> 0")
        n = self.num_envs
        require(is_int(n) and n >= 1, "num_envs", n, "an integer >= 1")
        check_run_length(self, n, "update")
        for name in ("chunk_steps", "max_steps"):
            value = getattr(self, name)
            require(
                value % n == 0,
                name,
                value,
                f"a multiple of num_envs ({n}): an update steps every environment once",
            )

    @property
    def num_updates(self) -> int:
        """Updates in a run: ``max_steps`` env steps, ``num_envs`` per update."""
        return self.max_steps // self.num_envs

    @property
    def chunk_updates(self) -> int:
        """Updates per chunk but maybe the last: ``chunk_steps``' worth, at most the run."""
        return min(self.chunk_steps, self.max_steps) // self.num_envs

    @property
    def chunk_length(self) -> int:
        """Env steps per chunk but maybe the last: ``chunk_steps``, at most the run."""
        return self.chunk_updates * self.num_envs

    @property
    def num_chunks(self) -> int:
        """Chunks in a run, a checkpoint after each; the last may be shorter (its updates
        past the run are masked)."""
        return -(-self.num_updates // self.chunk_updates)

    def notes(self) -> tuple[str, ...]:
        """What the driver prints before training: a shorter last chunk."""
        last = self.max_steps - (self.num_chunks - 1) * self.chunk_length
        if last == self.chunk_length:
            return ()
        return (
            f"{self.num_chunks} chunks of {self.chunk_length} env steps, the last of {last} "
            f"(max_steps {self.max_steps} is not a multiple of chunk_steps)",
        )

    @property
    def features(self) -> CoarseFeatures:
        """The critic's features ``phi``."""
        return CoarseFeatures(self.bins, self.bin_lows, self.bin_highs)


AGENTS: dict[str, dict[str, Any]] = {
    "misspecified": {"num_hyperplanes": 0, "robust": False},
    "asap": {"num_hyperplanes": 1, "robust": False},
    "robust-asap": {"num_hyperplanes": 1, "robust": True},
}


def agent_config(agent: str, **overrides: Any) -> ActorCriticConfig:
    """The config of one of the paper's three linear agents, with ``overrides``.

    The fields the agent's name sets (``AGENTS[agent]``) cannot be overridden.
    """
    require(agent in AGENTS, "agent", agent, f"one of {sorted(AGENTS)}")
    fixed = sorted(set(overrides) & set(AGENTS[agent]))
    require(not fixed, "overrides", fixed, f"free of the fields {agent!r} sets")
    return ActorCriticConfig(**AGENTS[agent], **overrides)


@struct.dataclass
class ActorCriticState:
    """Everything a run carries between chunks (a pytree: checkpoint it, vmap it)."""

    policy: policies.AsapParams
    critic: jax.Array  # w, V(s) = phi(s)^T w
    actor: Actor
    hyperparams: Any  # the traced step sizes (hyperparams_class(ActorCriticConfig))
    key: jax.Array
    env_steps: jax.Array  # environment steps taken, all environments together


def td_error(
    env: Any,
    features: CoarseFeatures,
    critic: jax.Array,
    transition: NominalStep,
    gamma: float,
    models: Any | None,
) -> jax.Array:
    """The TD error of one transition, or its robust TD error (eq. 1) when ``models`` is given.

    Args:
      env: the environment (its physics steps every model for the robust target).
      features: ``phi``; ``critic``: ``w``.
      transition: one step in the nominal model.
      gamma: discount.
      models: batched params of the uncertainty set, or ``None`` for the TD error of
        the observed transition.
    """
    value = lambda s_next, params: features(env.observation(s_next, params)) @ critic
    if models is None:
        bootstrap = (1.0 - transition.terminated.astype(jnp.float32)) * (
            features(transition.next_obs) @ critic
        )
        target = transition.reward + gamma * bootstrap
    else:
        target = robust_target(env, transition.state, transition.action, models, value, gamma)
    return target - features(transition.obs) @ critic


def make_actor_critic(
    config: ActorCriticConfig, uncertainty_set: UncertaintySet, env: Any | None = None
) -> Algorithm:
    """The online actor-critic as an :class:`~robust_options.algorithm.Algorithm`.

    Args:
      config: the agent.
      uncertainty_set: the models of the robust TD error; its ``nominal`` is the model
        acted in. A non-robust agent acts in the same nominal and carries the set (the
        one it is evaluated and saved with) without using it.
      env: the environment (default CartPole).

    A chunk scans ``config.chunk_updates`` updates, each stepping every environment
    once; in a shorter last chunk the updates past ``max_steps`` are masked (they leave
    the state unchanged and count in no metric).

    Metrics per chunk (:data:`~robust_options.algorithm.METRICS`), over its updates within
    the run: ``chunk_return`` (mean over the episodes that ended in the chunk, NaN if
    none), ``chunk_episodes``, ``td_error_abs`` (mean ``|delta|``), ``value`` (mean
    ``V(s)``), ``entropy`` (mean policy entropy over visited states), ``env_steps`` and
    the flags ``nonfinite_loss`` and ``done``.
    """
    env = envs.make("CartPole") if env is None else env
    check_set(env, uncertainty_set)
    nominal = uncertainty_set.nominal
    models = uncertainty_set.params if config.robust else None
    features, scale = config.features, config.partition_scale
    num_actions = env.num_actions(nominal)

    def init(key: jax.Array, hp: Any) -> ActorCriticState:
        policy_key, env_key, run_key = jax.random.split(key, 3)
        policy = policies.init_params(
            policy_key, config.num_hyperplanes, len(scale) + 1, num_actions, config.init_scale
        )
        return ActorCriticState(
            policy=policy,
            critic=jnp.zeros(features.size, jnp.float32),
            actor=reset_actor(env, nominal, env_key, config.num_envs),
            hyperparams=hp,
            key=run_key,
            env_steps=jnp.zeros((), jnp.int32),
        )

    def update(state: ActorCriticState, _: Any) -> tuple[ActorCriticState, tuple]:
        valid = state.env_steps < config.max_steps
        key, step_key = jax.random.split(state.key)
        actor, transition = act(env, nominal, state.policy, scale, state.actor, step_key)
        delta = jax.vmap(td_error, in_axes=(None, None, None, 0, None, None))(
            env, features, state.critic, transition, config.gamma, models
        )
        phi = jax.vmap(features)(transition.obs)
        psi = jax.vmap(partition_features, in_axes=(0, None))(transition.obs, scale)
        score = jax.vmap(policies.grad_log_prob, in_axes=(None, 0, 0))(
            state.policy, psi, transition.action
        )
        critic = state.critic + state.hyperparams.critic_lr * jnp.mean(delta[:, None] * phi, axis=0)
        policy = jax.tree.map(
            lambda p, g: (
                p + state.hyperparams.actor_lr * jnp.tensordot(delta, g, 1) / delta.shape[0]
            ),
            state.policy,
            score,
        )
        log_pi = jax.vmap(policies.log_action_probs, in_axes=(None, 0))(state.policy, psi)
        entropy = -jnp.sum(jnp.exp(log_pi) * log_pi, axis=-1)
        new_state = state.replace(
            policy=policy,
            critic=critic,
            actor=actor,
            key=key,
            env_steps=state.env_steps + delta.shape[0],
        )
        value = phi @ state.critic
        kept = keep_valid(valid, new_state, state)
        return kept, (valid, transition, jnp.abs(delta), value, entropy)

    def run_chunk(state: ActorCriticState) -> tuple[ActorCriticState, dict[str, jax.Array]]:
        state, (valid, transitions, td_abs, value, entropy) = jax.lax.scan(
            update, state, length=config.chunk_updates
        )
        td_error_abs = valid_mean(td_abs, valid)
        metrics = {
            **episode_metrics(transitions.replace(done=transitions.done & valid[:, None])),
            "td_error_abs": td_error_abs,
            "value": valid_mean(value, valid),
            "entropy": valid_mean(entropy, valid),
            "env_steps": state.env_steps,
            **chunk_flags(td_error_abs),
        }
        return state, metrics

    return linear_algorithm(config, init, run_chunk, scale, env, uncertainty_set)
