"""Stopping a long-running loop on a signal: the first SIGTERM or SIGINT asks it to stop, and inside a
block marked interruptible (a PPO update) the stop arrives at once, as an exception.

Used by the services and by ``planrl train --local`` alike, so it needs nothing but the standard library.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterator


class Interrupted(BaseException):
    """Raised by ``StopSignal.interrupting`` when a stop signal arrives inside a long step (a PPO update)."""


class StopSignal:
    """Set by SIGTERM or SIGINT (the first one; a second SIGINT raises KeyboardInterrupt as usual), or
    when the parent that started us with ``--exit-with-parent`` is gone, so no service outlives ``planrl up``."""

    def __init__(self, exit_with_parent: bool = False) -> None:
        self.event = threading.Event()
        self.parent = os.getppid() if exit_with_parent else None
        self.reason = ""
        self._interruptible = False
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, self._on_signal)
            signal.signal(signal.SIGINT, self._on_signal)

    def _on_signal(self, number: int, frame: object) -> None:
        if self.event.is_set() and number == signal.SIGINT:
            raise KeyboardInterrupt
        self.set(signal.Signals(number).name)
        if self._interruptible:
            self._interruptible = False
            raise Interrupted(self.reason)

    @contextlib.contextmanager
    def interrupting(self) -> Iterator[None]:
        """Inside the block a stop signal raises ``Interrupted`` (in the main thread, between two Python
        steps, e.g. between minibatches) instead of waiting for the block to end: SIGTERM then stops a
        minutes-long update within seconds, before ``planrl up``'s grace period ends in SIGKILL."""
        if self.is_set():
            raise Interrupted(self.reason)
        self._interruptible = True
        try:
            yield
        finally:
            self._interruptible = False

    def set(self, reason: str) -> None:
        self.reason = self.reason or reason
        self.event.set()

    def is_set(self) -> bool:
        if self.parent is not None and os.getppid() != self.parent:
            self.set("parent exited")
        return self.event.is_set()

    def wait(self, seconds: float) -> bool:
        """Sleep up to ``seconds`` unless stopped; True when stopped."""
        return self.event.wait(seconds) or self.is_set()
