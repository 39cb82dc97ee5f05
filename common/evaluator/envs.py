"""The evaluator's env worker processes, made to die with the evaluator.

A killed evaluator (``kill -9``, the OOM killer) used to leave its gymnasium workers behind; each then
found its pipe broken and printed a BrokenPipeError traceback into the log of the evaluator that
``planrl up`` had restarted meanwhile. Each worker now dies with its parent (``common.child_process``)
and treats a broken pipe as the end it is.
"""

from __future__ import annotations

from typing import Any

from gymnasium.vector import async_vector_env

from common.child_process import die_with_parent


def worker(*args: Any, **kwargs: Any) -> None:
    """gymnasium's AsyncVectorEnv worker, dying with the evaluator and silent about a broken pipe."""
    die_with_parent()
    try:
        async_vector_env._async_worker(*args, **kwargs)
    except (BrokenPipeError, EOFError, ConnectionResetError):
        pass
