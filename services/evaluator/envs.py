"""The evaluator's env worker processes, made to die with the evaluator.

A killed evaluator (``kill -9``, the OOM killer) used to leave its gymnasium workers behind; each then
found its pipe broken and printed a BrokenPipeError traceback into the log of the evaluator that
``planrl up`` had restarted meanwhile. Here each worker asks the kernel for SIGKILL when its parent dies
(Linux; elsewhere ``planrl up`` still kills the whole process group) and treats a broken pipe as the
end it is.
"""

from __future__ import annotations

import ctypes
import multiprocessing
import os
import signal
from typing import Any

from gymnasium.vector import async_vector_env

PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):  # not Linux
        return
    parent = multiprocessing.parent_process()
    if parent is not None and os.getppid() != parent.pid:  # it died before prctl took effect
        os._exit(0)


def worker(*args: Any, **kwargs: Any) -> None:
    """gymnasium's AsyncVectorEnv worker, dying with the evaluator and silent about a broken pipe."""
    _die_with_parent()
    try:
        async_vector_env._async_worker(*args, **kwargs)
    except (BrokenPipeError, EOFError, ConnectionResetError):
        pass
