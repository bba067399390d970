"""The deep family as ``train.py`` drives it: config -> uncertainty sets (once) -> Trainer."""

from __future__ import annotations

from typing import Any

from robust_options.deep import ALGORITHMS, DQNConfig, make_train
from robust_options.deep.config import chunk_notes
from robust_options.trainer import Built, Family, Trainer

PROGRESS = ("env_steps", "episodes", "episode_return", "loss", "epsilon")


def build(algo: str, overrides: dict[str, Any]) -> Built:
    """DQN, Option-DQN, RO-DQN, soft-robust or domain randomisation (``ALGORITHMS``), from
    overrides prepared by :func:`robust_options.algorithms.build`."""
    config = DQNConfig(**{**overrides, "algo": algo})
    sets = config.uncertainty_sets()
    dqn = make_train(config, sets)
    trainer = Trainer(
        init=dqn.init,
        run_chunk=dqn.run_chunk,
        num_chunks=config.num_chunks,
        policy=lambda state, task: dqn.agent.greedy_policy(state.params, task),
        uncertainty=dict(zip(config.tasks, sets, strict=True)),
        progress=PROGRESS,
        notes=chunk_notes(config),
    )
    return Built(config, trainer)


FAMILY = Family(DQNConfig, tuple(ALGORITHMS), build, fixed=("algo",))
