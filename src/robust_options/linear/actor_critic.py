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
* ``robust_asap``: one option hyperplane, robust TD error over the uncertainty set.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from robust_options import envs
from robust_options.config import is_int, is_real, require
from robust_options.envs import uncertainty
from robust_options.evaluate import Policy
from robust_options.linear import policies
from robust_options.linear.features import (
    CARTPOLE_HIGHS,
    CARTPOLE_LOWS,
    CARTPOLE_SCALE,
    CoarseFeatures,
    partition_features,
)
from robust_options.linear.rollout import (
    Actor,
    Trainer,
    Transition,
    act,
    asap_policy,
    chunked_train,
    episode_metrics,
    reset_actor,
)
from robust_options.linear.validation import validate_common
from robust_options.robust import robust_target


@dataclasses.dataclass(frozen=True)
class ActorCriticConfig:
    """Online (robust) actor-critic; validated on construction.

    Attributes:
      num_hyperplanes: ASAP option hyperplanes ``K`` (``2^K`` options); 0 is the limited
        policy of the misspecified agent.
      robust: critic learns from the robust TD error (eq. 1) instead of the TD error.
      gamma: discount.
      actor_lr, critic_lr: constant step sizes (the paper: "a constant learning rate").
        They are the initial ``runner_state.step_sizes`` and can be vmapped from there;
        the defaults come from the grid of ``benchmarks/linear_cartpole.py --grid``.
      num_envs: environments stepped in parallel, their updates averaged (1: the
        paper's single online stream).
      steps_per_chunk: environment steps per ``run_chunk``; ``num_chunks`` per ``train``.
      init_scale: standard deviation of the initial policy parameters.
      bins, bin_lows, bin_highs: the critic's coarse binary features ``phi``
        (:class:`~robust_options.linear.features.CoarseFeatures`).
      partition_scale: per-dimension scale of ``psi(x) = [x / scale, 1]``.
    """

    num_hyperplanes: int = 1
    robust: bool = False
    gamma: float = 0.99
    actor_lr: float = 0.05
    critic_lr: float = 0.2
    num_envs: int = 1
    steps_per_chunk: int = 20_000
    num_chunks: int = 10
    init_scale: float = 0.1
    bins: tuple[int, ...] = (1, 1, 8, 5)
    bin_lows: tuple[float, ...] = CARTPOLE_LOWS
    bin_highs: tuple[float, ...] = CARTPOLE_HIGHS
    partition_scale: tuple[float, ...] = CARTPOLE_SCALE

    def __post_init__(self) -> None:
        validate_common(self)
        require(is_real(self.critic_lr) and self.critic_lr > 0, "critic_lr", self.critic_lr, "> 0")
        for name in ("num_envs", "steps_per_chunk"):
            require(
                is_int(getattr(self, name)) and getattr(self, name) >= 1,
                name,
                getattr(self, name),
                "an integer >= 1",
            )

    @property
    def features(self) -> CoarseFeatures:
        """The critic's features ``phi``."""
        return CoarseFeatures(self.bins, self.bin_lows, self.bin_highs)


AGENTS: dict[str, dict[str, Any]] = {
    "misspecified": {"num_hyperplanes": 0, "robust": False},
    "asap": {"num_hyperplanes": 1, "robust": False},
    "robust_asap": {"num_hyperplanes": 1, "robust": True},
}


def agent_config(agent: str, **overrides: Any) -> ActorCriticConfig:
    """The config of one of the paper's three linear agents, with ``overrides``."""
    require(agent in AGENTS, "agent", agent, f"one of {sorted(AGENTS)}")
    return ActorCriticConfig(**{**AGENTS[agent], **overrides})


@struct.dataclass
class StepSizes:
    """The traced hyperparameters, kept in the runner state so a sweep can vmap them."""

    actor: jax.Array
    critic: jax.Array


@struct.dataclass
class ActorCriticState:
    """Everything a run carries between chunks (a pytree: checkpoint it, vmap it)."""

    policy: policies.AsapParams
    critic: jax.Array  # w, V(s) = phi(s)^T w
    actor: Actor
    step_sizes: StepSizes
    key: jax.Array
    env_steps: jax.Array  # environment steps taken, all environments together


def td_error(
    env: Any,
    features: CoarseFeatures,
    critic: jax.Array,
    transition: Transition,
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
        target = robust_target(env, transition.physics, transition.action, models, value, gamma)
    return target - features(transition.obs) @ critic


def make_train(
    config: ActorCriticConfig,
    env: Any | None = None,
    uncertainty_set: uncertainty.UncertaintySet | None = None,
    nominal: Any | None = None,
) -> Trainer:
    """The online actor-critic as a :class:`~robust_options.linear.rollout.Trainer`.

    Args:
      config: the agent.
      env: the environment (default CartPole).
      uncertainty_set: the models of the robust TD error (default: the paper's 5 pole
        lengths, ``paper_set(env.name, 0)``); unused when ``config.robust`` is false.
      nominal: the model the agent acts in (default ``env.default_params``, half-length
        0.5 m for CartPole).

    Metrics per chunk: ``episode_return`` (mean over episodes that ended in the chunk,
    NaN if none), ``episodes``, ``td_error_abs`` (mean ``|delta|``), ``value`` (mean
    ``V(s)``), ``entropy`` (mean policy entropy over visited states) and ``env_steps``.
    """
    env = envs.make("CartPole") if env is None else env
    nominal = env.default_params if nominal is None else nominal
    if config.robust:
        uncertainty_set = (
            uncertainty.paper_set(env.name, 0) if uncertainty_set is None else uncertainty_set
        )
        models = uncertainty_set.params
    else:
        models = None
    features, scale = config.features, config.partition_scale
    num_actions = env.num_actions(nominal)

    def init(key: jax.Array) -> ActorCriticState:
        policy_key, env_key, run_key = jax.random.split(key, 3)
        policy = policies.init_params(
            policy_key, config.num_hyperplanes, len(scale) + 1, num_actions, config.init_scale
        )
        return ActorCriticState(
            policy=policy,
            critic=jnp.zeros(features.size, jnp.float32),
            actor=reset_actor(env, nominal, env_key, config.num_envs),
            step_sizes=StepSizes(jnp.float32(config.actor_lr), jnp.float32(config.critic_lr)),
            key=run_key,
            env_steps=jnp.zeros((), jnp.int32),
        )

    def update(state: ActorCriticState, _: Any) -> tuple[ActorCriticState, tuple]:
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
        critic = state.critic + state.step_sizes.critic * jnp.mean(delta[:, None] * phi, axis=0)
        policy = jax.tree.map(
            lambda p, g: p + state.step_sizes.actor * jnp.tensordot(delta, g, 1) / delta.shape[0],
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
        return new_state, (transition, jnp.abs(delta), value, entropy)

    def run_chunk(state: ActorCriticState) -> tuple[ActorCriticState, dict[str, jax.Array]]:
        state, (transitions, td_abs, value, entropy) = jax.lax.scan(
            update, state, length=config.steps_per_chunk
        )
        metrics = {
            **episode_metrics(transitions),
            "td_error_abs": td_abs.mean(),
            "value": value.mean(),
            "entropy": entropy.mean(),
            "env_steps": state.env_steps,
        }
        return state, metrics

    def policy_from_state(state: ActorCriticState, greedy: bool = False) -> Policy:
        return asap_policy(state.policy, scale, greedy)

    return Trainer(
        init=init,
        run_chunk=run_chunk,
        train=chunked_train(init, run_chunk, config.num_chunks),
        policy_from_state=policy_from_state,
    )
