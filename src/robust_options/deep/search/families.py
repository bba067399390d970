"""The families the search takes, and the little it needs of each: a :class:`Learner`.

A search trains every candidate with one compiled function, vmapped over the traced
hyperparameters, so a family is searchable when its run takes them as arrays: the deep
family (``DQN.train(key, Hyperparams)``) and the actor-critic family (``PPO.train(key,
{traced field: float32})``). :data:`ALGO_FAMILY` lists their algorithms (the
:mod:`robust_options.algorithms` registry's entries: config class, fixed fields);
:func:`learner` builds the :class:`Learner` of a base config. The linear families have no
traced hyperparameters and are not searched.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp

from robust_options import actor_critic, algorithms, deep
from robust_options.actor_critic.config import ACConfig
from robust_options.deep.config import DQNConfig
from robust_options.deep.hyperparams import hyperparams_of
from robust_options.envs.environment import Environment
from robust_options.envs.sets import UncertaintySet
from robust_options.evaluate import Policy
from robust_options.trainer import Family

AXIS = "members"  # the config x seed axis: the vmap axis name and the mesh axis


@dataclasses.dataclass(frozen=True)
class Learner:
    """One agent (the base config's static fields) as the search trains and evaluates it.

    Attributes:
      config: the base config.
      sets: each task's uncertainty set (its ``nominal`` is the model acted in).
      envs: each task's environment, in ``config.tasks`` order.
      train: ``train(key, hyperparams) -> (state, metrics)``, the whole run of one config x
        seed; ``metrics`` has a chunk axis and holds ``nonfinite_loss``. To be vmapped
        with ``axis_name=AXIS`` (:func:`~.members.vectorised`).
      policy: ``policy(state, task) -> policy(key, obs)``, the greedy policy of a run.
      hyperparams_of: a candidate config's traced fields, as ``train`` takes them.
    """

    config: Any
    sets: tuple[UncertaintySet, ...]
    envs: tuple[Environment, ...]
    train: Callable[[jax.Array, Any], tuple[Any, Mapping[str, jax.Array]]]
    policy: Callable[[Any, int], Policy]
    hyperparams_of: Callable[[Any], Any]

    def stack(self, configs: Sequence[Any]) -> Any:
        """The hyperparameters of ``configs`` on a leading axis (what ``train`` vmaps over)."""
        return jax.tree.map(lambda *x: jnp.stack(x), *(self.hyperparams_of(c) for c in configs))


def deep_learner(config: DQNConfig) -> Learner:
    """A deep (DQN family) agent; its conds share their predicates over the members
    (``DQN.shared``, the ``vmap`` axis :data:`AXIS`)."""
    dqn = deep.make_train(config, config.uncertainty_sets())
    dqn, agent = dataclasses.replace(dqn, axis_name=AXIS), dqn.agent
    return Learner(
        config=config,
        sets=agent.uncertainty,
        envs=agent.envs,
        train=dqn.train,
        policy=lambda state, task: agent.greedy_policy(state.params, task),
        hyperparams_of=hyperparams_of,
    )


def actor_critic_learner(config: ACConfig) -> Learner:
    """An actor-critic (deep ROPI family) agent; its hyperparameters are a dict."""
    ppo = actor_critic.make_train(config, config.uncertainty_sets())
    return Learner(
        config=config,
        sets=ppo.sets,
        envs=ppo.envs,
        train=ppo.train,
        policy=ppo.greedy_policy,
        hyperparams_of=lambda c: dataclasses.replace(ppo, config=c).hyperparams(),
    )


# The searchable families by config class, and their algorithms by name.
LEARNERS: dict[type, Callable[[Any], Learner]] = {
    DQNConfig: deep_learner,
    ACConfig: actor_critic_learner,
}
ALGO_FAMILY: dict[str, Family] = {
    a: f for f in algorithms.FAMILIES.values() if f.config_cls in LEARNERS for a in f.algos
}


def learner(config: Any) -> Learner:
    """The :class:`Learner` of ``config`` (a ``DQNConfig`` or an ``ACConfig``)."""
    make = LEARNERS.get(type(config))
    if make is None:
        names = ", ".join(c.__name__ for c in LEARNERS)
        raise ValueError(f"cannot search a {type(config).__name__}; searchable: {names}")
    return make(config)
