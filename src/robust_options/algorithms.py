"""The registry of algorithms that ``train.py`` and ``eval_sweep.py`` share.

Each family (deep: DQN and its option/robust variants; linear: the actor-critic agents
and batch ROPI) supplies a config dataclass and a ``build`` function that returns a
:class:`Built`: the trainer the runner drives, the uncertainty sets, and the learned
policy of one seed for evaluation. :func:`restore` rebuilds a saved run from its
``config.json`` and its latest checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from robust_options import dqn, envs, runner
from robust_options.checkpoint import Checkpoints
from robust_options.evaluate import Policy
from robust_options.linear import actor_critic, ropi


@dataclasses.dataclass(frozen=True)
class Built:
    """A configured algorithm, ready to train and evaluate.

    Attributes:
      config: the validated config (saved in config.json).
      trainer: what the runner drives.
      uncertainty: the uncertainty set of each task, by task name.
      policy: ``policy(state, task_index) -> policy(key, obs) -> action`` for one seed:
        greedy for the Q-learners, the ASAP policy's own draw for the linear agents.
      tasks: task names in the order of ``policy``'s index.
    """

    config: Any
    trainer: runner.Trainer
    uncertainty: dict[str, envs.uncertainty.UncertaintySet]
    policy: Callable[[Any, int], Policy]
    tasks: tuple[str, ...]


@dataclasses.dataclass(frozen=True)
class Family:
    """A config dataclass and how to build each of its ``algos`` from it."""

    config_cls: type
    algos: tuple[str, ...]
    build: Callable[[str, dict[str, Any]], Built]
    fixed: tuple[str, ...] = ()  # config fields the algorithm's name sets


def build_deep(algo: str, overrides: dict[str, Any]) -> Built:
    """DQN, Option-DQN, RO-DQN, soft-robust and domain randomisation (``dqn.ALGORITHMS``)."""
    config = dqn.DQNConfig(**{**overrides, "algo": algo})
    agent = dqn.make_train(config)
    trainer = runner.Trainer(
        init=agent.init,
        run_chunk=agent.run_chunk,
        num_chunks=config.num_chunks,
        labels=config.tasks,
        progress=("env_steps", "episodes", "recent_return", "loss", "epsilon"),
    )
    sets = dict(zip(config.tasks, agent.uncertainty, strict=True))
    return Built(config, trainer, sets, agent.greedy_policy, config.tasks)


LINEAR_AGENTS = {"misspecified": "misspecified", "asap": "asap", "robust-asap": "robust_asap"}


def _flag_divergence(run_chunk: Callable) -> Callable:
    """Adds ``nonfinite_loss``: the critic's TD error stopped being finite."""

    def wrapped(state: Any) -> tuple[Any, dict[str, jax.Array]]:
        state, metrics = run_chunk(state)
        return state, {**metrics, "nonfinite_loss": ~jnp.isfinite(metrics["td_error_abs"])}

    return wrapped


def _linear_built(config: Any, linear: Any, num_chunks: int) -> Built:
    """The linear agents learn CartPole against the paper's set (their default)."""
    trainer = runner.Trainer(
        init=linear.init, run_chunk=_flag_divergence(linear.run_chunk), num_chunks=num_chunks
    )
    sets = {"CartPole": envs.uncertainty.paper_set("CartPole", 0)}
    policy = lambda state, task: linear.policy_from_state(state)
    return Built(config, trainer, sets, policy, ("CartPole",))


def build_actor_critic(algo: str, overrides: dict[str, Any]) -> Built:
    """The paper's online linear agents: misspecified, ASAP and robust ASAP."""
    config = actor_critic.agent_config(LINEAR_AGENTS[algo], **overrides)
    return _linear_built(config, actor_critic.make_train(config), config.num_chunks)


def build_ropi(algo: str, overrides: dict[str, Any]) -> Built:
    """Batch ROPI (Algorithm 1): RPVI and the robust policy gradient."""
    del algo
    config = ropi.RopiConfig(**overrides)
    return _linear_built(config, ropi.make_train(config), config.num_chunks)


FAMILIES: dict[str, Family] = {
    "deep": Family(dqn.DQNConfig, tuple(dqn.ALGORITHMS), build_deep, ("algo",)),
    "linear": Family(
        actor_critic.ActorCriticConfig,
        tuple(LINEAR_AGENTS),
        build_actor_critic,
        ("num_hyperplanes", "robust"),
    ),
    "ropi": Family(ropi.RopiConfig, ("ropi",), build_ropi),
}
ALGO_FAMILY: dict[str, Family] = {a: f for f in FAMILIES.values() for a in f.algos}


def config_fields(algo: str) -> set[str]:
    """Fields a user may set for ``algo`` (those its name fixes excluded)."""
    family = ALGO_FAMILY[algo]
    return {f.name for f in dataclasses.fields(family.config_cls)} - set(family.fixed)


def build(algo: str, overrides: dict[str, Any]) -> Built:
    """The algorithm named ``algo`` with config ``overrides``; unknown names raise."""
    if algo not in ALGO_FAMILY:
        raise ValueError(f"unknown algorithm {algo!r}; choose one of {sorted(ALGO_FAMILY)}")
    return ALGO_FAMILY[algo].build(algo, overrides)


def restore(run_dir: str | os.PathLike) -> tuple[Built, Any, dict[str, Any]]:
    """A saved run: ``(built, state of every seed at its latest checkpoint, record)``."""
    path = os.path.join(run_dir, runner.CONFIG_FILE)
    if not os.path.exists(path):
        raise FileNotFoundError(f"{run_dir} is not a run directory: {path} does not exist")
    with open(path) as f:
        record = json.load(f)
    built = build(record["algo"], _from_json(record["algo"], record["config"]))
    keys = jax.random.split(jax.random.key(record["seed"]), record["seeds"])
    like = jax.eval_shape(jax.vmap(built.trainer.init), keys)
    checkpoints = Checkpoints(os.path.join(run_dir, "checkpoints"))
    try:
        latest = checkpoints.latest()
        if latest is None:
            raise FileNotFoundError(f"{run_dir} has no checkpoint yet")
        state = checkpoints.restore(latest, like)
    finally:
        checkpoints.close()
    return built, state, record


def _from_json(algo: str, saved: dict[str, Any]) -> dict[str, Any]:
    """Config values as the dataclass wants them (JSON turned tuples into lists)."""
    allowed = config_fields(algo)
    return {k: tuple(v) if isinstance(v, list) else v for k, v in saved.items() if k in allowed}
