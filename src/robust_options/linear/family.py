"""The linear agents as :class:`~robust_options.trainer.Family` objects for ``train.py``.

Each learns CartPole against the set its config names
(:func:`~robust_options.linear.model_set.model_set`: the paper's sampled pole lengths by
default), built here once and handed to ``make_train``, so the set a run saves is the one
its robust backup used.
"""

from __future__ import annotations

from typing import Any

from robust_options import envs
from robust_options.linear import actor_critic, ropi
from robust_options.linear.model_set import TASK, model_set
from robust_options.trainer import Built, Family


def build_actor_critic(algo: str, overrides: dict[str, Any]) -> Built:
    """The paper's online linear agents: misspecified, ASAP and robust ASAP."""
    config = actor_critic.agent_config(algo, **overrides)
    return Built(config, actor_critic.make_train(config, model_set(config), envs.make(TASK)))


def build_ropi(algo: str, overrides: dict[str, Any]) -> Built:
    """Batch ROPI (Algorithm 1): RPVI and the robust policy gradient."""
    del algo  # one algorithm
    config = ropi.RopiConfig(**overrides)
    return Built(config, ropi.make_train(config, model_set(config), envs.make(TASK)))


ACTOR_CRITIC = Family(
    actor_critic.ActorCriticConfig,
    tuple(actor_critic.AGENTS),
    build_actor_critic,
    fixed=("num_hyperplanes", "robust"),
)
ROPI = Family(ropi.RopiConfig, ("ropi",), build_ropi)
