"""One ``planrl up`` per run folder: an exclusive lock on ``<run_dir>/up.lock``, held while the run lasts.

Two runs in one folder would write the same checkpoint names, progress.csv and results. The lock is an
``flock`` on an open file, so it goes with the process that holds it, however that process ends (a
``kill -9`` leaves no stale lock); the file says who holds it (pid, router endpoint, start time), so the
refusal can name the running one.
"""

from __future__ import annotations

import fcntl
import os
import time
from pathlib import Path

from common.config import ConfigError

LOCK_NAME = "up.lock"


class RunLock:
    """``with RunLock(run_dir, "router tcp/127.0.0.1:7447"):`` — ConfigError naming the holder when the
    folder is in use."""

    def __init__(self, run_dir: str | Path, description: str) -> None:
        self.path = Path(run_dir) / LOCK_NAME
        self.description = description
        self._handle: int | None = None

    def acquire(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        handle = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(handle, 4096, 0).decode(errors="replace").strip() or "another planrl up"
            os.close(handle)
            raise ConfigError(f"{self.path.parent} is in use by {holder}; stop that run first, or use another "
                              f"--run-dir") from None
        self._handle = handle
        started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
        try:
            os.ftruncate(handle, 0)
            os.pwrite(handle, f"planrl up (pid {os.getpid()}, {self.description}, started {started})\n".encode(), 0)
        except OSError:  # a full disk: the lock holds all the same, the refusal then names no one
            pass

    def release(self) -> None:
        if self._handle is not None:
            os.close(self._handle)  # closing the file drops the lock; the file stays, naming the last holder
            self._handle = None

    def __enter__(self) -> RunLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()
