"""The static part of a deep agent: its tasks, sets, network inputs, Q-values and acting.

An :class:`Agent` holds what one config fixes (environments, uncertainty sets, network)
and turns arrays into arrays. Everything that changes during a run lives in the
:class:`~robust_options.qlearning.state.RunnerState`; the TD targets
(:mod:`~robust_options.qlearning.targets`), the update (:mod:`~robust_options.qlearning.update`),
acting (:mod:`~robust_options.qlearning.acting`) and the run (:mod:`~robust_options.qlearning.dqn`)
are free functions of an agent and arrays.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp

from robust_options import envs
from robust_options.algorithm import Policy, memoryless, told
from robust_options.envs.sets import UncertaintySet
from robust_options.nature import Nature
from robust_options.qlearning.config import DQNConfig, Hyperparams
from robust_options.qlearning.network import QNetwork, pad_observation


@dataclasses.dataclass(frozen=True)
class Agent:
    """Inputs, Q-values and acting of one config; built by :func:`~.make_dqn`.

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

    @property
    def natures(self) -> tuple[Nature, ...]:
        """Each task's nature: the models its environments act in (the per-step adversary
        resets in the nominal one and swaps models inside the step)."""
        c = self.config
        kind = "nominal" if c.switches.nature == "per-step" else c.switches.nature
        found = max(c.num_chunks - 1, 1) * c.adversary_found
        return tuple(Nature.of(kind, u, c.num_envs, found) for u in self.uncertainty)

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

    def q_grouped(self, params: Any, tasks: Sequence[int], obs: Sequence[jax.Array]) -> list:
        """Q-values of each task's inputs from its head, the trunk run once for all."""
        heads = [self.head(k) for k in tasks]
        return self.network.apply(params, list(obs), heads, method=QNetwork.grouped)

    # ---- the episode-static agent's model input -----------------------------------------
    @property
    def omega_size(self) -> int:
        """Width of the model input ``omega`` (0 unless ``model_input``)."""
        if not self.config.switches.model_input:
            return 0
        return max(len(u.values) for u in self.uncertainty)

    def omega(self, task: int, models: Any) -> jax.Array:
        """``omega``: each varied field of ``models`` scaled to [0, 1] over ``task``'s set.

        ``models`` may be batched (leading axes kept); a set whose field takes one value
        gives 0. Tasks varying fewer fields are padded with zeros to :attr:`omega_size`.
        """
        columns = []
        for name, values in self.uncertainty[task].values.items():
            lo, hi = float(values.min()), float(values.max())
            value = jnp.asarray(getattr(models, name), jnp.float32)
            columns.append((value - lo) / (hi - lo) if hi > lo else jnp.zeros_like(value))
        return pad_observation(jnp.stack(columns, axis=-1), self.omega_size)

    def policy_q(self, params: Any, task: int, obs: jax.Array, model: Any = None) -> jax.Array:
        """The Q-values the agent acts on: its head's, ``min_omega Q(s, a, omega)``, or
        ``Q(s, a, omega(model))``.

        The episode-static agent evaluates every model of the set and takes the worst: a
        greedy policy that is best against the worst fixed model the set holds. The
        privileged one is told ``model``, the params it acts in (batched like ``obs``).
        """
        if not self.config.switches.model_input:
            return self.q_values(params, task, obs)
        if self.config.switches.privileged:
            if model is None:
                raise ValueError(f"{self.config.algo} acts on the model it is in: give model")
            omega = jnp.broadcast_to(self.omega(task, model), (*obs.shape[:-1], self.omega_size))
            return self.q_values(params, task, jnp.concatenate([obs, omega], axis=-1))
        omega = self.omega(task, self.uncertainty[task].params)  # (K, F)
        shape = (*obs.shape[:-1], omega.shape[0])
        x = jnp.concatenate(
            [
                jnp.broadcast_to(obs[..., None, :], (*shape, obs.shape[-1])),
                jnp.broadcast_to(omega, (*shape, omega.shape[-1])),
            ],
            axis=-1,
        )
        return jnp.min(self.q_values(params, task, x), axis=-2)

    def epsilon(self, step: jax.Array, hp: Hyperparams) -> jax.Array:
        """Linear decay from ``epsilon_start`` to ``epsilon_end`` over ``exploration_steps``."""
        frac = jnp.clip(step / hp.exploration_steps, 0.0, 1.0)
        return hp.epsilon_start + frac * (hp.epsilon_end - hp.epsilon_start)

    def act(
        self,
        params: Any,
        task: int,
        obs: jax.Array,
        key: jax.Array,
        eps: jax.Array,
        model: Any = None,
    ) -> Any:
        """Epsilon-greedy action of ``task``'s head for padded observation ``obs`` in model
        ``model`` (seen by a privileged agent only)."""
        explore_key, action_key = jax.random.split(key)
        greedy = jnp.argmax(self.policy_q(params, task, obs, model))
        random = jax.random.randint(action_key, (), 0, self.network.num_actions)
        return jnp.where(jax.random.uniform(explore_key) < eps, random, greedy)

    def greedy_policy(self, params: Any, task: int) -> Policy:
        """The greedy policy of ``task``'s head, for evaluation; for a privileged agent one
        told the model (:func:`~robust_options.algorithm.told`).

        ``obs`` is the task's own observation (unpadded), as ``evaluate_grid`` gives it.
        """

        def act(key: jax.Array, obs: jax.Array, model: Any = None) -> jax.Array:
            del key
            q = self.policy_q(params, task, pad_observation(obs, self.input_size), model)
            return jnp.argmax(q, axis=-1)

        return told(act) if self.config.switches.privileged else memoryless(act)
