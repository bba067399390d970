"""Typed, frozen, validated configuration dataclasses, and CLIs generated from them.

Every algorithm's config is a frozen dataclass whose ``__post_init__`` checks each field
(:func:`require` and friends), so a bad value fails at construction with a message that
names the field and the value, long before anything is compiled. :func:`add_arguments`
turns the same dataclass into command-line flags, so defaults live in one place.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import math
import types
import typing
from collections.abc import Mapping
from typing import Any


def require(ok: bool, name: str, value: Any, requirement: str) -> None:
    """Raises ``ValueError("<name> must be <requirement>, got <value>")`` unless ``ok``."""
    if not ok:
        raise ValueError(f"{name} must be {requirement}, got {value!r}")


def is_int(value: Any) -> bool:
    """An integer that is not a bool."""
    return isinstance(value, int) and not isinstance(value, bool)


def is_real(value: Any) -> bool:
    """A finite int or float that is not a bool."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def require_positive_int(config: Any, *names: str) -> None:
    """Each named field of ``config`` is an integer > 0."""
    for name in names:
        value = getattr(config, name)
        require(is_int(value) and value > 0, name, value, "an integer > 0")


def require_positive_real(config: Any, *names: str) -> None:
    """Each named field of ``config`` is a finite number > 0."""
    for name in names:
        value = getattr(config, name)
        require(is_real(value) and value > 0, name, value, "a finite number > 0")


def field(default: Any, help: str, *, traced: bool = False) -> Any:
    """A config field with its meaning (shown by ``--help``) declared beside its default.

    ``traced=True`` marks a hyperparameter that reaches the compiled run as an array, so
    one compilation serves every value of it (a sweep over it is one ``vmap``); the
    others are static (array shapes, loop lengths, code paths). :func:`traced_fields`
    reads the mark, so a new traced hyperparameter is one declaration.
    """
    return dataclasses.field(default=default, metadata={"help": help, "traced": traced})


def traced_fields(cls: type) -> tuple[str, ...]:
    """The fields of config dataclass ``cls`` declared with ``field(..., traced=True)``."""
    return tuple(f.name for f in dataclasses.fields(cls) if f.metadata.get("traced", False))


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _optional(kind: Any) -> tuple[Any, bool]:
    """``(T, True)`` for ``T | None``, else ``(kind, False)``."""
    if typing.get_origin(kind) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(kind) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return kind, False


def _parser_of(kind: Any, optional: bool) -> Any:
    def parse(text: str) -> Any:
        if optional and text.lower() == "none":
            return None
        return kind(text)

    parse.__name__ = getattr(kind, "__name__", "value")
    return parse


def add_arguments(parser: argparse.ArgumentParser, cls: type, skip: tuple[str, ...] = ()) -> None:
    """Adds one ``--flag`` per field of dataclass ``cls`` (defaults stay in ``cls``)."""
    hints = typing.get_type_hints(cls)
    group = parser.add_argument_group(f"{cls.__name__} (defaults as shown)")
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        kind, optional = _optional(hints[f.name])
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        meaning = f.metadata.get("help")
        text = f"{meaning} (default: {default})" if meaning else f"default: {default}"
        common = {"default": argparse.SUPPRESS, "help": text.replace("%", "%%")}
        if kind is bool:
            group.add_argument(_flag(f.name), action=argparse.BooleanOptionalAction, **common)
        elif typing.get_origin(kind) is tuple:
            item = typing.get_args(kind)[0]
            group.add_argument(_flag(f.name), nargs="+", type=item, metavar=item.__name__, **common)
        elif typing.get_origin(kind) is typing.Literal:
            choices = typing.get_args(kind)
            group.add_argument(_flag(f.name), choices=choices, **common)
        else:
            group.add_argument(_flag(f.name), type=_parser_of(kind, optional), **common)


def overrides_from(namespace: argparse.Namespace, cls: type) -> dict[str, Any]:
    """The fields of ``cls`` that were given on the command line, as config values."""
    hints = typing.get_type_hints(cls)
    given = vars(namespace)
    out = {}
    for f in dataclasses.fields(cls):
        if f.name in given:
            value = given[f.name]
            kind, _ = _optional(hints[f.name])
            out[f.name] = tuple(value) if typing.get_origin(kind) is tuple else value
    return out


def prepare_overrides(overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Config ``overrides`` as a config takes them, with what a config must not do itself.

    Constructing a config has no side effects; this does the two that building one from
    user input needs, once, where the CLI builds it: the modules in ``plugins`` are
    imported (they register the tasks that validation then finds), and each
    ``uncertainty`` spec ``Task=FILE.json`` is replaced by the file's contents
    (:func:`robust_options.envs.specs.inline_spec`), so the config saved with a run holds
    the set itself, not a path that may change.
    """
    from robust_options.envs import specs  # the envs package imports jax and gymnasium ids

    out = dict(overrides)
    plugins = out.get("plugins", ())
    if isinstance(plugins, (tuple, list)):
        for module in plugins:
            try:
                importlib.import_module(module)
            except ImportError as err:
                raise ValueError(f"plugins: cannot import {module!r}: {err}") from None
    given = out.get("uncertainty")
    if isinstance(given, (tuple, list)) and all(isinstance(s, str) for s in given):
        out["uncertainty"] = tuple(specs.inline_spec(spec) for spec in given)
    return out
