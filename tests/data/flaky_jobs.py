"""Jobs for the worker-pool tests (importable by spawned workers): each job's behaviour is in its spec.

A job is ``(kind, marker_folder, value)``: "ok" returns value * 2; "fail_once" raises on its first attempt
(a marker file remembers the attempt across processes) and then succeeds; "always_fail" always raises;
"die_once" ends its worker process abruptly on the first attempt, as a simulator crash does.
"""

from __future__ import annotations

import os
from pathlib import Path


def work(job: tuple[str, str, int]) -> int:
    kind, folder, value = job
    marker = Path(folder) / f"{kind}_{value}"
    first = not marker.exists()
    marker.touch()
    if kind == "fail_once" and first:
        raise RuntimeError(f"first attempt of {value} fails")
    if kind == "always_fail":
        raise RuntimeError(f"{value} always fails")
    if kind == "die_once" and first:
        os._exit(3)
    return value * 2
