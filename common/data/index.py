"""The index of a collection: its settings and one entry per route or episode, in ``<folder>/index.json``.

    {"format": 1, "settings": {...how it was collected...},
     "entries": {"route_0003": {"key": 3, "file": "route_0003.h5", "status": "done", "attempts": 1,
                                "steps": 812, "record": {...}, "error": ""}, ...}}

``status`` is "done" (the file is whole and listed) or "failed" (``error`` says why). The collector
rewrites the index atomically after every route, so after a crash or Ctrl-C it tells which routes are
finished. ``merge_indexes`` joins collections made on several machines (``--routes`` subsets of one
suite, same settings) into one index whose file paths point into their folders.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from common.atomic_file import write_atomically

INDEX_NAME = "index.json"
FORMAT_VERSION = 1
SUBSET_SETTINGS = ("routes",)
"""Settings that may differ between the parts of one collection."""


class CollectionError(ValueError):
    """An index that cannot be read, or collections that do not belong together."""


def index_path(folder: str | Path) -> Path:
    path = Path(folder)
    return path if path.suffix == ".json" else path / INDEX_NAME


def read_index(folder: str | Path) -> dict[str, Any]:
    path = index_path(folder)
    try:
        index = json.loads(path.read_text())
    except FileNotFoundError:
        raise CollectionError(f"{path} does not exist: not a collection folder") from None
    except (OSError, json.JSONDecodeError) as error:
        raise CollectionError(f"cannot read {path}: {error}") from None
    if index.get("format") != FORMAT_VERSION or not isinstance(index.get("entries"), dict):
        raise CollectionError(f"{path}: index format {index.get('format')!r}, this code reads {FORMAT_VERSION}")
    return index


def write_index(folder: str | Path, index: dict[str, Any]) -> None:
    text = json.dumps(index, indent=1, sort_keys=True, default=str).encode()
    write_atomically(index_path(folder), lambda stream: stream.write(text))


def new_index(settings: dict[str, Any]) -> dict[str, Any]:
    return {"format": FORMAT_VERSION, "settings": settings, "entries": {}}


def settings_differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """The settings (outside SUBSET_SETTINGS) in which two collections differ, as 'name: old -> new'."""
    names = sorted((set(old) | set(new)) - set(SUBSET_SETTINGS))
    return [f"{name}: {old.get(name)!r} -> {new.get(name)!r}" for name in names if old.get(name) != new.get(name)]


def done_entries(index: dict[str, Any]) -> list[dict[str, Any]]:
    """Finished entries in key order."""
    entries = [entry for entry in index["entries"].values() if entry.get("status") == "done"]
    return sorted(entries, key=lambda entry: entry["key"])


def merge_indexes(out: str | Path, sources: list[str | Path]) -> dict[str, Any]:
    """One index in ``out`` over the finished entries of ``sources`` (folders or index files). Their
    settings must agree; a route finished in two sources is taken from the first. Files stay where they
    are: entries point at them relative to ``out``."""
    out = Path(out)
    merged: dict[str, Any] | None = None
    for source in sources:
        index = read_index(source)
        folder = index_path(source).parent
        if merged is None:
            merged = new_index({**index["settings"], "routes": "merged"})
        else:
            differences = settings_differences(merged["settings"], index["settings"])
            if differences:
                raise CollectionError(f"{source} was collected with other settings: {'; '.join(differences)}")
        for name, entry in index["entries"].items():
            if entry.get("status") != "done" or merged["entries"].get(name, {}).get("status") == "done":
                continue
            file = Path(os.path.relpath((folder / entry["file"]).resolve(), out.resolve()))
            merged["entries"][name] = {**entry, "file": file.as_posix()}
    if merged is None:
        raise CollectionError("nothing to merge: give at least one collection folder")
    out.mkdir(parents=True, exist_ok=True)
    write_index(out, merged)
    return merged
