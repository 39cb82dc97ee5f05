"""Worker processes that die with their parent.

A parent killed with SIGKILL (``kill -9``, the OOM killer) runs no clean-up, so its spawned workers
would drive on to the end of their episode or route and then print a BrokenPipeError traceback into
the log of whoever restarted the parent. A worker calls ``die_with_parent()`` first thing: the kernel
then sends it SIGKILL when the parent goes (Linux; elsewhere ``planrl up`` still kills the whole
process group).
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal

PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):  # not Linux
        return
    parent = multiprocessing.parent_process()
    if parent is not None and os.getppid() != parent.pid:  # it died before prctl took effect
        os._exit(0)
