"""Shared small configs and builders for the tests (import them: ``from conftest import ...``)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from robust_options import deep
from robust_options.envs.uncertainty import UncertaintySet

# A CartPole-only deep config small enough to compile and run in a second or two.
SMALL_DEEP: dict[str, Any] = dict(
    tasks=("CartPole",),
    total_episodes=None,
    max_steps=100,
    chunk_steps=50,
    buffer_size=128,
    batch_size=8,
    learning_starts=20,
    target_update_every=10,
    exploration_steps=100,
    hidden_size=32,
)


def small_deep(**changes: Any) -> deep.DQNConfig:
    """:data:`SMALL_DEEP` with ``changes``."""
    return deep.DQNConfig(**{**SMALL_DEEP, **changes})


def agent_of(config: deep.DQNConfig, sets: Sequence[UncertaintySet] | None = None) -> deep.DQN:
    """The agent of ``config`` against ``sets`` (default: the config's own, built once)."""
    return deep.make_train(config, config.uncertainty_sets() if sets is None else sets)
