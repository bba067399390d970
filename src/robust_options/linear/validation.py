"""Validation shared by the linear configs: every error names the field and its value.

A linear run's length, ``max_steps``, and its chunks, ``chunk_steps``, are env steps summed
over the ``num_envs`` environments, as in every family: :func:`check_run_length`.
"""

from __future__ import annotations

from typing import Any

from robust_options.config import is_int, is_real, require, require_positive_int


def validate_common(config: Any) -> None:
    """Checks the fields both linear configs share (``ActorCriticConfig``, ``RopiConfig``).

    ``config.features`` builds the :class:`~robust_options.linear.features.CoarseFeatures`,
    which validates ``bins``, ``bin_lows`` and ``bin_highs``.
    """
    n = len(config.features.bins)
    k = config.num_hyperplanes
    require(is_int(k) and 0 <= k <= 8, "num_hyperplanes", k, "an integer in [0, 8]")
    require(isinstance(config.robust, bool), "robust", config.robust, "a bool")
    require(is_real(config.gamma) and 0.0 <= config.gamma < 1.0, "gamma", config.gamma, "in [0, 1)")
    require(is_real(config.actor_lr) and config.actor_lr > 0, "actor_lr", config.actor_lr, "> 0")
    require(
        is_real(config.init_scale) and config.init_scale >= 0,
        "init_scale",
        config.init_scale,
        ">= 0",
    )
    scale = config.partition_scale
    ok = len(scale) == n and all(is_real(s) and s > 0 for s in scale)
    require(ok, "partition_scale", scale, f"{n} positive numbers (one per state dimension)")


def check_run_length(config: Any, unit: int, what: str) -> None:
    """``max_steps`` and ``chunk_steps`` are integers > 0 and a run is at least one ``what``
    (``unit`` env steps: an update, an iteration). Call once the fields ``unit`` is made
    of (``num_envs``, ...) are valid."""
    require_positive_int(config, "max_steps", "chunk_steps")
    steps = config.max_steps
    require(steps >= unit, "max_steps", steps, f"at least one {what} ({unit} env steps)")
