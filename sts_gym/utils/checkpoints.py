"""Checkpoint files: written atomically, so that a kill mid-save never leaves a torn one."""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Iterator
from typing import IO, Any


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, text: bool = False) -> Iterator[IO[Any]]:
    """Open a temporary file next to ``path`` for writing (binary, or UTF-8 text); on success it replaces
    ``path`` in one step.

    Readers see the old file or the complete new one, never a torn one (a run killed mid-save, a full disk).
    On error the temporary file is removed and ``path`` is left as it was.
    """
    path = os.fspath(path)
    folder, name = os.path.split(os.path.abspath(path))
    # Hidden and not named model_<it>.pt, so nothing lists it as a checkpoint while it is written.
    tmp = os.path.join(folder, f".{name}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        with open(tmp, "x" if text else "xb", encoding="utf-8" if text else None) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())  # the data is on disk before the name points at it
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
        raise
