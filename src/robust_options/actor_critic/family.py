"""The actor-critic family as ``train.py`` drives it: config -> sets (once) -> Trainer."""

from __future__ import annotations

from typing import Any

from robust_options.actor_critic import ALGORITHMS, ACConfig, make_train
from robust_options.trainer import Built, Family, Trainer

PROGRESS = ("env_steps", "episodes", "episode_return", "loss", "entropy")


def build(algo: str, overrides: dict[str, Any]) -> Built:
    """PPO, its robust-critic variants (deep ROPI), DR, EPOpt or the worst-model nature."""
    config = ACConfig(**{**overrides, "algo": algo})
    sets = config.uncertainty_sets()
    ppo = make_train(config, sets)
    trainer = Trainer(
        init=ppo.init,
        run_chunk=ppo.run_chunk,
        num_chunks=config.num_chunks,
        policy=ppo.greedy_policy,
        uncertainty=dict(zip(config.tasks, sets, strict=True)),
        progress=PROGRESS,
        notes=config.notes(),
    )
    return Built(config, trainer)


FAMILY = Family(ACConfig, tuple(ALGORITHMS), build, fixed=("algo",))
