"""Staged, atomic output directories: written whole into a temporary directory, then moved.

A sweep, an audit and a fresh run directory each write several files into ``--out``. A
reader should find either all of them or none: :func:`staged_output` hands out a
temporary directory beside ``out`` (on the same file system, so the final move is one
``rename``), and moves it into ``out`` only when the ``with`` block ends without an
error; an error removes it, and ``out`` is as it was. An existing, non-empty ``out`` is
refused unless the caller was told to overwrite it (:func:`refuse_existing`), and is
then replaced only by complete output.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator


def holds_output(out: str | os.PathLike) -> bool:
    """Whether ``out`` exists and is not an empty directory (a file counts as output)."""
    out = os.fspath(out)
    return os.path.exists(out) and (not os.path.isdir(out) or bool(os.listdir(out)))


def refuse_existing(out: str | os.PathLike, *, overwrite: bool, refusal: str | None = None) -> None:
    """Raises ``FileExistsError(refusal)`` if ``out`` holds output and ``overwrite`` is off.

    ``refusal`` is the message (default: ``"<out> exists; pass --overwrite or choose
    another --out"``). Call it before long work, so that a refusal costs nothing;
    :func:`staged_output` checks again when its block starts.
    """
    if holds_output(out) and not overwrite:
        out = os.fspath(out)
        raise FileExistsError(refusal or f"{out} exists; pass --overwrite or choose another --out")


@contextlib.contextmanager
def staged_output(
    out: str | os.PathLike,
    *,
    overwrite: bool,
    refusal: str | None = None,
    prefix: str = ".staged-",
) -> Iterator[str]:
    """Yields a fresh temporary directory; on a clean exit it becomes ``out``.

    Args:
      out: the directory the output is for (its parent is created if missing).
      overwrite: replace an ``out`` that holds output; else it is refused
        (:func:`refuse_existing`, with ``refusal``) before the block runs.
      refusal: the refusal's message.
      prefix: the temporary directory's name prefix (it lives beside ``out``).

    An error inside the block removes the temporary directory and leaves ``out``
    untouched. The replaced ``out`` is moved aside first and removed only once the new
    one is in place; if that move fails, it is put back.
    """
    out = os.path.abspath(os.fspath(out))
    refuse_existing(out, overwrite=overwrite, refusal=refusal)
    parent = os.path.dirname(out)
    os.makedirs(parent, exist_ok=True)
    staging = tempfile.mkdtemp(prefix=prefix, dir=parent)
    try:
        yield staging
        _move_into(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


def _move_into(staging: str, out: str) -> None:
    """Renames ``staging`` to ``out``, replacing what ``out`` held only once it succeeded."""
    if not os.path.lexists(out):
        os.replace(staging, out)
        return
    old = tempfile.mkdtemp(prefix=".replaced-", dir=os.path.dirname(out))
    aside = os.path.join(old, "out")
    os.replace(out, aside)
    try:
        os.replace(staging, out)
    except BaseException:
        os.replace(aside, out)
        raise
    finally:
        shutil.rmtree(old, ignore_errors=True)
