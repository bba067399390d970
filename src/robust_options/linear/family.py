"""The linear agents as :class:`~robust_options.algorithm.Family` objects.

Each learns CartPole against the set its config names
(:func:`~robust_options.linear.model_set.model_set`: the paper's sampled pole lengths by
default), built here once and handed to the agent, so the set a run saves is the one
its robust backup used.
"""

from __future__ import annotations

from typing import Any

from robust_options import envs
from robust_options.algorithm import Algorithm, Family
from robust_options.linear import actor_critic, ropi
from robust_options.linear.model_set import TASK, model_set


def make_actor_critic(
    config: actor_critic.ActorCriticConfig, axis_name: str | None = None
) -> Algorithm:
    """The paper's online linear agents: misspecified, ASAP and robust ASAP."""
    del axis_name  # no cond whose predicate a search's runs could share
    return actor_critic.make_actor_critic(config, model_set(config), envs.make(TASK))


def make_ropi(config: ropi.RopiConfig, axis_name: str | None = None) -> Algorithm:
    """Batch ROPI (Algorithm 1): RPVI and the robust policy gradient."""
    del axis_name
    return ropi.make_ropi(config, model_set(config), envs.make(TASK))


def configure_ropi(algo: str, overrides: dict[str, Any]) -> ropi.RopiConfig:
    """Batch ROPI's config (one algorithm)."""
    del algo
    return ropi.RopiConfig(**overrides)


LINEAR = Family(
    "linear",
    actor_critic.ActorCriticConfig,
    tuple(actor_critic.AGENTS),
    lambda algo, overrides: actor_critic.agent_config(algo, **overrides),
    make_actor_critic,
    fixed=("num_hyperplanes", "robust"),
)
ROPI = Family("ropi", ropi.RopiConfig, ("ropi",), configure_ropi, make_ropi)
