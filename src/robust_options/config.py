"""Typed, frozen, validated configuration dataclasses, and CLIs generated from them.

Every algorithm's config is a frozen dataclass whose ``__post_init__`` checks each field
(:func:`require` and friends), so a bad value fails at construction with a message that
names the field and the value, long before anything is compiled. :func:`add_arguments`
turns the same dataclass into command-line flags, so defaults live in one place.
:func:`prepare_overrides` does what building a config from user input needs and a config
must not do itself: it imports the plugins (:func:`import_plugin`: a module name or a
``.py`` file) and reads ``Task=FILE.json`` sets.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import hashlib
import importlib
import math
import os
import sys
import types
import typing
from collections.abc import Mapping
from typing import Any

# The exit status of every refusal of bad input by the command lines (argparse's own).
BAD_INPUT = 2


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


def override(cls: type, name: str, default: Any) -> Any:
    """Field ``name`` of config dataclass ``cls`` with another default, for a subclass: its
    meaning and its traced mark kept, so a field is still declared once."""
    base = next(f for f in dataclasses.fields(cls) if f.name == name)
    return dataclasses.field(default=default, metadata=base.metadata)


def traced_fields(cls: type) -> tuple[str, ...]:
    """The fields of config dataclass ``cls`` declared with ``field(..., traced=True)``."""
    return tuple(f.name for f in dataclasses.fields(cls) if f.metadata.get("traced", False))


@functools.cache
def hyperparams_class(cls: type) -> type:
    """The pytree of ``cls``' traced fields (:func:`traced_fields`), in declaration order:
    a ``flax.struct`` dataclass named ``<cls>Hyperparams`` whose fields are float32 arrays
    (integer fields as floats, exact below 2**24). Generated, so it cannot drift from the
    config."""
    from flax import struct  # jax starts only where a run is built

    name = f"{cls.__name__.removesuffix('Config')}Hyperparams"
    body = {
        "__annotations__": dict.fromkeys(traced_fields(cls), "jax.Array"),
        "__module__": cls.__module__,
        "__doc__": f"The traced hyperparameters of a {cls.__name__}, float32 arrays.",
    }
    return struct.dataclass(type(name, (), body))


def hyperparams_of(config: Any) -> Any:
    """``config``'s traced fields as float32 scalars (:func:`hyperparams_class`): what an
    algorithm's ``init`` takes; stack several to ``vmap`` training over configs."""
    import jax.numpy as jnp

    cls = hyperparams_class(type(config))
    names = traced_fields(type(config))
    return cls(**{name: jnp.asarray(getattr(config, name), jnp.float32) for name in names})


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
    user input needs, once, where the CLI builds it: each of the ``plugins`` is imported
    (:func:`import_plugin`; they register the tasks that validation then finds) and kept
    as :func:`import_plugin` names it (a file by its absolute path), and each
    ``uncertainty`` spec ``Task=FILE.json`` is replaced by the file's contents
    (:func:`robust_options.envs.specs.inline_spec`), so the config saved with a run holds
    the set itself, not a path that may change.
    """
    from robust_options.envs import specs  # the envs package imports jax and gymnasium ids

    out = dict(overrides)
    plugins = out.get("plugins")
    if isinstance(plugins, (tuple, list)) and all(isinstance(p, str) for p in plugins):
        out["plugins"] = tuple(import_plugin(p) for p in plugins)
    given = out.get("uncertainty")
    if isinstance(given, (tuple, list)) and all(isinstance(s, str) for s in given):
        out["uncertainty"] = tuple(specs.inline_spec(spec) for spec in given)
    return out


# ---- plugins: modules or .py files that register tasks (robust_options.envs.register) ----
def is_plugin_file(plugin: str) -> bool:
    """Whether a plugin names a file (it ends in ``.py`` or holds a ``/``), not a module."""
    return plugin.endswith(".py") or "/" in plugin or os.sep in plugin


def file_sha256(path: str | os.PathLike) -> str:
    """The sha256 of a file's bytes, in hex."""
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).hexdigest()


def plugin_module_name(path: str | os.PathLike) -> str:
    """The module a plugin file is imported as: its name without ``.py``, as Python would
    import it from its folder (so a run that saved that module name finds it too)."""
    return os.path.splitext(os.path.basename(path))[0]


def code_sha256(module: types.ModuleType) -> str | None:
    """The sha256 of the code ``module`` was imported from (None: not from a file)."""
    known = getattr(module, "__plugin_sha256__", None)
    source = getattr(module, "__file__", None)
    if known is None and source and source.endswith(".py") and os.path.isfile(source):
        return file_sha256(source)
    return known


def import_plugin_file(path: str, source: str | None = None) -> types.ModuleType:
    """The plugin file ``path`` (absolute) imported as :func:`plugin_module_name`, from
    ``source`` (a copy of it; default: ``path``), once: a module imported for ``path``
    already, or from the same code, is returned as it is.

    The bytes hashed are the bytes run: the module's ``__plugin_sha256__`` is their
    sha256, its ``__plugin_paths__`` the paths it was imported for. A module of that name
    from other code is refused.
    """
    name = plugin_module_name(path)
    loaded = sys.modules.get(name)
    if loaded is not None and path in getattr(loaded, "__plugin_paths__", ()):
        return loaded
    source = source or path
    try:
        with open(source, "rb") as f:
            code = f.read()
    except OSError as err:
        raise ValueError(f"plugins: cannot import {path!r}: {err.strerror}: {source}") from None
    sha = hashlib.sha256(code).hexdigest()
    if loaded is not None:
        if code_sha256(loaded) == sha:
            loaded.__plugin_paths__ = {*getattr(loaded, "__plugin_paths__", ()), path}
            return loaded
        raise ValueError(
            f"plugins: cannot import {path!r} as module {name!r}: a module of that name is "
            f"imported already, from {getattr(loaded, '__file__', None) or 'elsewhere'}; "
            "rename the file"
        )
    module = types.ModuleType(name)
    module.__file__, module.__plugin_paths__, module.__plugin_sha256__ = source, {path}, sha
    sys.modules[name] = module  # before its code runs, as an import does (dataclasses need it)
    try:
        exec(compile(code, source, "exec"), module.__dict__)
    except Exception as err:
        del sys.modules[name]
        raise ValueError(
            f"plugins: importing {source} raised {type(err).__name__}: {err}"
        ) from None
    return module


def import_plugin(plugin: str) -> str:
    """Imports a plugin, a module name or a ``.py`` file; returns it as a config keeps it:
    a module by its name, a file by its absolute path.

    A module name that is not on the import path is looked for as a file in the working
    directory (``a.b`` as ``a/b.py``). A plugin that cannot be imported is refused by
    name, saying what was tried.
    """
    if is_plugin_file(plugin):
        path = os.path.abspath(plugin)
        import_plugin_file(path)
        return path
    try:
        importlib.import_module(plugin)
        return plugin
    except ModuleNotFoundError as err:
        if not (err.name and (plugin == err.name or plugin.startswith(err.name + "."))):
            raise ValueError(f"plugins: importing {plugin!r} failed: {err}") from None
    except Exception as err:
        raise ValueError(
            f"plugins: importing {plugin!r} raised {type(err).__name__}: {err}"
        ) from None
    local = os.path.abspath(plugin.replace(".", os.sep) + ".py")
    if os.path.isfile(local):
        import_plugin_file(local)
        return local
    raise ValueError(
        f"plugins: cannot import {plugin!r}: no module of that name is on the import path "
        f"(sys.path), and there is no file {local}; give the plugin's file "
        f"(--plugins path/to/{plugin.rpartition('.')[2]}.py)"
    )
