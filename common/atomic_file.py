"""Whole-or-nothing file writes: a crash leaves the old file or the new one, never half of one.

Checkpoints, the evaluator's ``best.pt`` and a collection's index are all written this way, under a
temporary name beside the target, flushed to disk, then renamed over it (and the folder flushed, so the
rename itself survives a power cut).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO


def write_atomically(path: Path, write: Callable[[BinaryIO], Any]) -> None:
    """``write(stream)`` into a temporary file beside ``path``, then renamed over it. The file gets the
    permissions of any new file (mkstemp's would be 0600, unreadable to the run's other users)."""
    path = Path(path)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.stem}_", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(temporary, 0o666 & ~_umask())
        with os.fdopen(handle, "wb") as stream:
            write(stream)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    directory_handle = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(directory_handle)
    finally:
        os.close(directory_handle)


def _umask() -> int:
    # os.umask can only be read by setting it, which races with other threads creating files
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except OSError:
        pass
    return 0o022
