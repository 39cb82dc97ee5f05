"""The evaluator's env worker processes, made to die with the evaluator.

A killed evaluator (``kill -9``, the OOM killer) used to leave its gymnasium workers behind; each then
found its pipe broken and printed a BrokenPipeError traceback into the log of the evaluator that
``planrl up`` had restarted meanwhile. Each worker now dies with its parent (``common.child_process``)
and treats a broken pipe as the end it is. The other way round, a stop signal reaches the whole process
group, so the workers can die before the evaluator closes them (``Envs``).
"""

from __future__ import annotations

import warnings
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


class Envs(async_vector_env.AsyncVectorEnv):
    """gymnasium's AsyncVectorEnv, closing quietly when its workers are gone first: with a step still
    pending, gymnasium's close raises EOFError (which replaced the ``Interrupted`` that ends a score
    part-way) and, the envs left open, raises it again from ``__del__`` as a traceback in the log."""

    def close_extras(self, timeout: float | None = None, terminate: bool = False) -> None:
        try:
            with warnings.catch_warnings():  # a step left pending by an interruption is expected here
                warnings.filterwarnings("ignore", message=".*while waiting for a pending call")
                super().close_extras(timeout, terminate)
        except (EOFError, BrokenPipeError, ConnectionResetError):
            for process in self.processes:
                if process.is_alive():
                    process.terminate()
                process.join(timeout=5.0)
