"""Helpers for typed, frozen, validated configuration dataclasses.

Every algorithm's config is a frozen dataclass whose ``__post_init__`` calls
:func:`require` on each field, so a bad value fails at construction with a message that
names the field and the value, long before anything is compiled.
"""

from __future__ import annotations

from typing import Any


def require(ok: bool, name: str, value: Any, requirement: str) -> None:
    """Raises ``ValueError("<name> must be <requirement>, got <value>")`` unless ``ok``."""
    if not ok:
        raise ValueError(f"{name} must be {requirement}, got {value!r}")
