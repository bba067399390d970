"""The Q-learning family as an :class:`~robust_options.algorithm.Algorithm`: config ->
uncertainty sets (once) -> the chunked run."""

from __future__ import annotations

from robust_options.algorithm import Algorithm, Family, default_configure
from robust_options.qlearning import Q_ALGORITHMS, DQNConfig, make_dqn

PROGRESS = ("env_steps", "episodes", "episode_return", "loss", "epsilon")


def make_train(config: DQNConfig, axis_name: str | None = None) -> Algorithm:
    """DQN, Option-DQN, RO-DQN and their robust variants (:data:`Q_ALGORITHMS`).

    ``axis_name`` names the ``vmap`` axis over runs, if any: the run's conds then share
    their predicates over it (:meth:`~robust_options.qlearning.dqn.DQN.shared`).
    """
    sets = config.uncertainty_sets()
    dqn = make_dqn(config, sets, axis_name=axis_name)
    agent = dqn.agent
    return Algorithm(
        config=config,
        sets=dict(zip(config.tasks, sets, strict=True)),
        init=dqn.init,
        run_chunk=dqn.run_chunk,
        num_chunks=config.num_chunks,
        policy=lambda state, task: agent.greedy_policy(state.params, task),
        progress=PROGRESS,
        notes=config.notes(),
    )


FAMILY = Family(
    "qlearning", DQNConfig, tuple(Q_ALGORITHMS), default_configure(DQNConfig), make_train, ("algo",)
)
