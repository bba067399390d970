"""The Q-learning half of a deep agent: network layout, targets, loss, update, acting.

:class:`QLearner` holds what is static about one config (environments, uncertainty sets,
network) and turns arrays into arrays; the run (:mod:`robust_options.deep.agent`) adds
the replay buffer, acting in the environments and the chunked scan. Every method that
uses a traced hyperparameter takes the run's :class:`~robust_options.deep.config.Hyperparams`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import optax

from robust_options import envs
from robust_options.deep import targets
from robust_options.deep.config import DQNConfig, Hyperparams, learning_rate
from robust_options.deep.layout import task_slice
from robust_options.deep.network import QNetwork, pad_observation
from robust_options.deep.replay import Transition
from robust_options.envs.uncertainty import UncertaintySet
from robust_options.evaluate import Policy


@dataclasses.dataclass(frozen=True)
class QLearner:
    """The targets, loss and update of one config; see :func:`~robust_options.deep.make_train`.

    Attributes:
      config: the hyperparameters.
      envs: one environment per task.
      uncertainty: each task's uncertainty set; its ``nominal`` is the model acted in.
      network: the Q-network (one head, or one per task).
    """

    config: DQNConfig
    envs: tuple[envs.Environment, ...]
    uncertainty: tuple[UncertaintySet, ...]
    network: QNetwork

    @property
    def num_tasks(self) -> int:
        """Tasks learnt in the one network."""
        return len(self.envs)

    @property
    def input_size(self) -> int:
        """Width of the shared input layout (the longest observation)."""
        return max(env.observation_size for env in self.envs)

    def head(self, task: int) -> int:
        """The head that acts and learns for ``task``: its own option, or the single head."""
        return task if self.config.switches.option_heads else 0

    def nominal(self, task: int) -> Any:
        """The params of ``task``'s nominal model (the one the agent acts in)."""
        return self.uncertainty[task].nominal

    def observe(self, task: int, s: jax.Array, params: Any) -> jax.Array:
        """Padded network input of physical state ``s`` (batched or not) of ``task``."""
        observation = self.envs[task].observation
        for _ in range(s.ndim - 1):
            observation = jax.vmap(observation, in_axes=(0, None))
        return pad_observation(observation(s, params), self.input_size)

    def q_values(self, params: Any, task: int, obs: jax.Array) -> jax.Array:
        """Q-values of padded observations ``obs`` from ``task``'s head."""
        return self.network.apply(params, obs, self.head(task))

    def make_optimizer(self, hp: Hyperparams) -> optax.GradientTransformation:
        """Global-norm clipping, then Adam, at (traced) hyperparameters ``hp``.

        Built inside the traced function, so its constants may be tracers; the state's
        structure does not depend on ``hp``. The rate anneals as :func:`learning_rate`.
        """
        return optax.chain(
            optax.clip_by_global_norm(hp.max_grad_norm),
            optax.adam(learning_rate(self.config, hp.learning_rate), eps=hp.adam_eps),
        )

    def value_fn(self, target_params: Any, task: int, online_params: Any) -> targets.ValueFn:
        """``V(s', params)`` of ``task``'s physical next states (double DQN: online picks)."""

        def value(s_next: jax.Array, params: Any) -> jax.Array:
            obs = self.observe(task, s_next, params)
            q_target = self.q_values(target_params, task, obs)
            double = self.config.double_dqn
            return targets.greedy_value(
                q_target, self.q_values(online_params, task, obs) if double else None
            )

        return value

    def td_target(
        self, target_params: Any, task: int, batch: Transition, hp: Hyperparams, online_params: Any
    ) -> jax.Array:
        """The TD target of each transition of ``batch`` (one task, leading batch axis)."""
        value = self.value_fn(target_params, task, online_params)
        kind = self.config.switches.target
        if kind == "nominal":
            return targets.nominal_target(batch, value, self.nominal(task), hp.gamma)
        models = self.uncertainty[task].params
        observed = self.config.nominal_reward_termination
        return targets.model_target(batch, self.envs[task], models, value, hp.gamma, kind, observed)

    def task_loss(
        self, params: Any, task: int, batch: Transition, target: jax.Array, hp: Hyperparams
    ) -> jax.Array:
        """Mean Huber TD loss of ``task``'s head on a batch of that task's transitions."""
        q = self.q_values(params, task, self.observe(task, batch.state, self.nominal(task)))
        return targets.huber_td_loss(q, batch.action, target, hp.huber_delta)

    def loss(self, params: Any, batch: Transition, target: jax.Array, hp: Hyperparams) -> jax.Array:
        """Sum over tasks of :meth:`task_loss`; ``batch`` leaves are ``(num_tasks, B, ...)``."""
        return sum(
            self.task_loss(params, k, task_slice(batch, k), target[k], hp)
            for k in range(self.num_tasks)
        )

    def update(
        self, params: Any, target_params: Any, opt_state: Any, batch: Transition, hp: Hyperparams
    ) -> tuple[Any, Any, jax.Array]:
        """One gradient step: ``(params, opt_state, loss)``.

        The targets are computed first, outside the differentiated function: no gradient
        flows into them and autodiff never traces the (robust) target computation.
        """
        target = jnp.stack(
            [
                self.td_target(target_params, k, task_slice(batch, k), hp, params)
                for k in range(self.num_tasks)
            ]
        )
        loss, grads = jax.value_and_grad(self.loss)(params, batch, target, hp)
        updates, opt_state = self.make_optimizer(hp).update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    def epsilon(self, step: jax.Array, hp: Hyperparams) -> jax.Array:
        """Linear decay from ``epsilon_start`` to ``epsilon_end`` over ``exploration_steps``."""
        frac = jnp.clip(step / hp.exploration_steps, 0.0, 1.0)
        return hp.epsilon_start + frac * (hp.epsilon_end - hp.epsilon_start)

    def act(self, params: Any, task: int, obs: jax.Array, key: jax.Array, eps: jax.Array) -> Any:
        """Epsilon-greedy action of ``task``'s head for padded observation ``obs``."""
        explore_key, action_key = jax.random.split(key)
        greedy = jnp.argmax(self.q_values(params, task, obs))
        random = jax.random.randint(action_key, (), 0, self.network.num_actions)
        return jnp.where(jax.random.uniform(explore_key) < eps, random, greedy)

    def greedy_policy(self, params: Any, task: int) -> Policy:
        """``policy(key, obs) -> action``: greedy in ``task``'s head, for evaluation.

        ``obs`` is the task's own observation (unpadded), as ``evaluate_grid`` gives it.
        """

        def policy(key: jax.Array, obs: jax.Array) -> jax.Array:
            del key
            q = self.q_values(params, task, pad_observation(obs, self.input_size))
            return jnp.argmax(q, axis=-1)

        return policy
