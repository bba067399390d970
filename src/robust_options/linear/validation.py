"""Validation shared by the linear configs: every error names the field and its value."""

from __future__ import annotations

from typing import Any

from robust_options.config import is_int, is_real, require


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
        is_int(config.num_chunks) and config.num_chunks >= 1,
        "num_chunks",
        config.num_chunks,
        "an integer >= 1",
    )
    require(
        is_real(config.init_scale) and config.init_scale >= 0,
        "init_scale",
        config.init_scale,
        ">= 0",
    )
    scale = config.partition_scale
    ok = len(scale) == n and all(is_real(s) and s > 0 for s in scale)
    require(ok, "partition_scale", scale, f"{n} positive numbers (one per state dimension)")
