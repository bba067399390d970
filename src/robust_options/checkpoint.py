"""Orbax checkpoints of a run's whole state (all seeds), one per finished chunk.

The runner state of every algorithm is a pytree (network and optimiser state, replay
buffer, env states, PRNG keys, counters), so restoring the latest checkpoint and running
the remaining chunks reproduces an uninterrupted run exactly (same machine). Orbax cannot
save arrays of zero size (the misspecified agent's empty option hyperplanes): they are
saved as ``None`` and rebuilt from ``like`` on restore. A field of the state that a run
leaves ``None`` (the deep state's box draws, in a run that draws none) is not written, so
that the checkpoints written before the field was added restore into it.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any

import jax
import jax.numpy as jnp
import orbax.checkpoint as ocp


def _is_empty(x: Any) -> bool:
    return math.prod(x.shape) == 0


def _written(state: Any) -> Any:
    """What a checkpoint holds of ``state``: a dataclass state's fields by name (as orbax
    writes a dataclass), the ``None`` ones left out; another state as it is."""
    if not dataclasses.is_dataclass(state):
        return state
    names = (f.name for f in dataclasses.fields(state) if f.metadata.get("pytree_node", True))
    return {n: getattr(state, n) for n in names if getattr(state, n) is not None}


class Checkpoints:
    """Saves and restores the runner state under ``directory`` by chunk index."""

    def __init__(self, directory: str | os.PathLike, max_to_keep: int = 2) -> None:
        options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True)
        self._manager = ocp.CheckpointManager(os.path.abspath(directory), options=options)

    def latest(self) -> int | None:
        """Index of the last saved chunk, or ``None`` when nothing was saved."""
        return self._manager.latest_step()

    def save(self, chunk: int, state: Any) -> None:
        """Writes ``state`` as the checkpoint after ``chunk`` chunks; blocks until done."""
        saved = jax.tree.map(lambda x: None if _is_empty(x) else x, _written(state))
        self._manager.save(chunk, args=ocp.args.StandardSave(saved))
        self._manager.wait_until_finished()

    def restore(self, chunk: int, like: Any) -> Any:
        """The state saved after ``chunk`` chunks, with the structure and dtypes of ``like``."""
        empty = lambda x: None if _is_empty(x) else ocp.utils.to_shape_dtype_struct(x)
        target = _written(like)
        restored = self._manager.restore(
            chunk, args=ocp.args.StandardRestore(jax.tree.map(empty, target))
        )
        leaves, treedef = jax.tree.flatten(target)
        loaded = jax.tree.leaves(restored, is_leaf=lambda x: x is None)
        state = treedef.unflatten(
            [
                jnp.zeros(x.shape, x.dtype) if _is_empty(x) else r
                for x, r in zip(leaves, loaded, strict=True)
            ]
        )
        return dataclasses.replace(like, **state) if dataclasses.is_dataclass(like) else state

    def close(self) -> None:
        """Waits for pending saves and releases the manager."""
        self._manager.close()
