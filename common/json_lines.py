"""Append-only line files that a process killed mid-write does not poison.

results.jsonl, announcements.jsonl, an evaluation's ``OUT.partial`` (JSON lines) and progress.csv gain one
line per event and are read back when their writer starts again. A kill while a line is written leaves
it torn: no newline at its end. Appended to as it is, the next line would be glued to the torn one and
lost with it at the next read, and so on at every restart. So readers take only complete lines, and a
writer cuts a torn line off before it appends.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import IO, Any

log = logging.getLogger(__name__)


def complete_lines(path: Path) -> list[tuple[int, str]]:
    """The lines of ``path`` that end in a newline, as (number, text); none if there is no file."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return []
    return _numbered(data[:data.rfind(b"\n") + 1])


def cut_torn_line(path: Path) -> list[tuple[int, str]]:
    """Cut a last line without its newline off ``path`` and return the complete lines kept, as
    ``complete_lines`` does: for its one writer, before it appends (a reader beside a live writer must not
    cut, the line may be being written)."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return []
    end = data.rfind(b"\n") + 1
    if end < len(data):
        log.warning("%s: its last line was cut short (a process stopped while writing it); its %d bytes are "
                    "dropped", path, len(data) - end)
        with path.open("r+b") as stream:
            stream.truncate(end)
    return _numbered(data[:end])


def _numbered(whole: bytes) -> list[tuple[int, str]]:
    return list(enumerate(whole.decode("utf-8", errors="replace").splitlines(), 1))


def append_json(stream: IO[str], value: Any) -> None:
    """Write ``value`` as one line and flush it, so that a process killed next loses nothing written."""
    stream.write(json.dumps(value) + "\n")
    stream.flush()
