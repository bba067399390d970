"""Orbax checkpoints of a run's whole state (all seeds), one per finished chunk.

The runner state of every algorithm is a pytree (network and optimiser state, replay
buffer, env states, PRNG keys, counters), so restoring the latest checkpoint and running
the remaining chunks reproduces an uninterrupted run exactly (same machine).
"""

from __future__ import annotations

import os
from typing import Any

import jax
import orbax.checkpoint as ocp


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
        self._manager.save(chunk, args=ocp.args.StandardSave(state))
        self._manager.wait_until_finished()

    def restore(self, chunk: int, like: Any) -> Any:
        """The state saved after ``chunk`` chunks, with the structure and dtypes of ``like``."""
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, like)
        return self._manager.restore(chunk, args=ocp.args.StandardRestore(abstract))

    def close(self) -> None:
        self._manager.close()
