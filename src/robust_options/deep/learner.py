"""The Q-learning half of a deep agent: network layout, targets, loss, update, acting.

:class:`QLearner` holds what is static about one config (environments, uncertainty sets,
network) and turns arrays into arrays; the run (:mod:`robust_options.deep.agent`) adds
the replay buffer, acting in the environments and the chunked scan. Every method that
uses a traced hyperparameter takes the run's :class:`~robust_options.deep.config.Hyperparams`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import optax

from robust_options import envs, robust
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

    def q_grouped(self, params: Any, tasks: Sequence[int], obs: Sequence[jax.Array]) -> list:
        """Q-values of each task's observations from its head, the trunk run once for all."""
        heads = [self.head(k) for k in tasks]
        return self.network.apply(params, list(obs), heads, method=QNetwork.grouped)

    def next_outcomes(self, task: int, batch: Transition) -> tuple[jax.Array, jax.Array, jax.Array]:
        """``(obs(s'), r, terminated)`` the TD target bootstraps from, for ``task``'s batch.

        Nominal: the stored outcome, ``(B, ...)``. Robust and soft-robust: every model of
        the task's set steps the stored physical state (``(B, K, ...)``), with each model's
        own reward and termination, or the stored ones (``nominal_reward_termination``).
        """
        if self.config.switches.target == "nominal":
            obs = self.observe(task, batch.next_state, self.nominal(task))
            return obs, batch.reward, batch.terminated
        env, models = self.envs[task], self.uncertainty[task].params
        stored = (batch.reward, batch.terminated)
        observed = stored if self.config.nominal_reward_termination else None
        outcomes = jax.vmap(robust.model_outcomes, in_axes=(None, 0, 0, None, 0))
        s_next, reward, terminated = outcomes(env, batch.state, batch.action, models, observed)
        observe = lambda s, p: self.observe(task, s, p)
        obs = jax.vmap(observe, in_axes=(1, 0), out_axes=1)(s_next, models)
        return obs, reward, terminated

    def td_targets(
        self,
        target_params: Any,
        tasks: Sequence[int],
        batches: Sequence[Transition],
        hp: Hyperparams,
        online_params: Any,
    ) -> list[jax.Array]:
        """The TD target of every transition of each task's batch (:mod:`.targets`).

        One target-network pass (and, for double DQN, one online pass) serves every task
        and model; the robust reductions are :data:`robust_options.robust.REDUCTIONS`.
        """
        outcomes = [self.next_outcomes(k, b) for k, b in zip(tasks, batches, strict=True)]
        obs = [o for o, _, _ in outcomes]
        q_target = self.q_grouped(target_params, tasks, obs)
        double = self.config.double_dqn
        q_online = self.q_grouped(online_params, tasks, obs) if double else [None] * len(obs)
        kind = self.config.switches.target
        out = []
        for (_, reward, terminated), qt, qo in zip(outcomes, q_target, q_online, strict=True):
            y = robust.backup(reward, terminated, targets.greedy_value(qt, qo), hp.gamma)
            out.append(y if kind == "nominal" else robust.REDUCTIONS[kind](y, axis=1))
        return out

    def td_target(
        self, target_params: Any, task: int, batch: Transition, hp: Hyperparams, online_params: Any
    ) -> jax.Array:
        """:meth:`td_targets` of one task's batch."""
        return self.td_targets(target_params, [task], [batch], hp, online_params)[0]

    def loss(self, params: Any, batch: Transition, target: jax.Array, hp: Hyperparams) -> jax.Array:
        """Sum over tasks of each head's mean Huber TD loss; leaves ``(num_tasks, B, ...)``."""
        tasks = range(self.num_tasks)
        obs = [self.observe(k, batch.state[k], self.nominal(k)) for k in tasks]
        q = self.q_grouped(params, tasks, obs)
        return sum(
            targets.huber_td_loss(q[k], batch.action[k], target[k], hp.huber_delta) for k in tasks
        )

    def task_loss(
        self, params: Any, task: int, batch: Transition, target: jax.Array, hp: Hyperparams
    ) -> jax.Array:
        """Mean Huber TD loss of ``task``'s head on a batch of that task's transitions."""
        q = self.q_values(params, task, self.observe(task, batch.state, self.nominal(task)))
        return targets.huber_td_loss(q, batch.action, target, hp.huber_delta)

    def update(
        self, params: Any, target_params: Any, opt_state: Any, batch: Transition, hp: Hyperparams
    ) -> tuple[Any, Any, jax.Array]:
        """One gradient step: ``(params, opt_state, loss)``.

        The targets are computed first, outside the differentiated function: no gradient
        flows into them and autodiff never traces the (robust) target computation.
        """
        tasks = range(self.num_tasks)
        batches = [task_slice(batch, k) for k in tasks]
        target = jnp.stack(self.td_targets(target_params, tasks, batches, hp, params))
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
