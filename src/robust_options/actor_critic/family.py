"""The actor-critic family as an :class:`~robust_options.algorithm.Algorithm`: config ->
uncertainty sets (once) -> the chunked run."""

from __future__ import annotations

from robust_options.actor_critic import AC_ALGORITHMS, ACConfig, make_ppo
from robust_options.algorithm import Algorithm, Family, default_configure

PROGRESS = ("env_steps", "episodes", "episode_return", "loss", "entropy")


def make_train(config: ACConfig, axis_name: str | None = None) -> Algorithm:
    """PPO, its robust-critic variants (deep ROPI), DR, EPOpt or the worst-model nature."""
    del axis_name  # no cond whose predicate a search's runs could share
    sets = config.uncertainty_sets()
    ppo = make_ppo(config, sets)
    return Algorithm(
        config=config,
        sets=dict(zip(config.tasks, sets, strict=True)),
        init=ppo.init,
        run_chunk=ppo.run_chunk,
        num_chunks=config.num_chunks,
        policy=ppo.greedy_policy,
        progress=PROGRESS,
        notes=config.notes(),
    )


FAMILY = Family(
    "actor-critic",
    ACConfig,
    tuple(AC_ALGORITHMS),
    default_configure(ACConfig),
    make_train,
    ("algo",),
)
