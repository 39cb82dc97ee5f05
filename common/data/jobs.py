"""Run independent jobs in N spawned worker processes, each job retried once when it fails.

A worker is a fresh interpreter (spawn context), so each holds its own libsumo simulation; it keeps its
env between jobs. A job fails when it raises, or when its worker process dies under it (SUMO crashing
the interpreter breaks the whole pool: every job then running counts one failed attempt, and a new pool
takes over). ``report`` is called in the parent, once per job, as soon as the job is settled.
"""

from __future__ import annotations

import collections
import dataclasses
import multiprocessing
import signal
from collections.abc import Callable, Hashable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any


@dataclasses.dataclass(frozen=True)
class Outcome:
    key: Hashable
    result: Any
    """What the job returned; None when it failed."""
    attempts: int
    errors: tuple[str, ...]
    """One line per failed attempt."""

    @property
    def ok(self) -> bool:
        return self.result is not None


def _describe(error: BaseException) -> str:
    if isinstance(error, BrokenProcessPool):
        return "the worker process died (a crash in the simulator?)"
    return f"{type(error).__name__}: {error}"


def run_jobs(jobs: dict[Hashable, Any], work: Callable[[Any], Any], workers: int,
             report: Callable[[Outcome], None], attempts: int = 2,
             initializer: Callable[[], None] | None = None) -> None:
    """``work(jobs[key])`` for every key in ``workers`` processes; ``work`` must be a module-level function
    returning something other than None."""
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    pending = collections.deque(jobs)
    tries: collections.Counter = collections.Counter()
    errors: dict[Hashable, list[str]] = collections.defaultdict(list)
    context = multiprocessing.get_context("spawn")

    def settle(key: Hashable, future: Future) -> bool:
        """Report a finished attempt or queue the retry; True when the pool broke under it."""
        try:
            result = future.result()
        except BaseException as error:  # noqa: BLE001 - anything a job raises is that job's failure
            if isinstance(error, KeyboardInterrupt):
                raise
            errors[key].append(_describe(error))
            if tries[key] < attempts:
                pending.append(key)
            else:
                report(Outcome(key, None, tries[key], tuple(errors[key])))
            return isinstance(error, BrokenProcessPool)
        if result is None:
            raise TypeError(f"job {key!r} returned None; jobs must return a result")
        report(Outcome(key, result, tries[key], tuple(errors[key])))
        return False

    while pending:
        pool = ProcessPoolExecutor(workers, mp_context=context, initializer=initializer)
        running: dict[Future, Hashable] = {}
        broken = False
        try:
            while pending or running:
                while pending and len(running) < workers and not broken:
                    key = pending.popleft()
                    tries[key] += 1
                    running[pool.submit(work, jobs[key])] = key
                if not running:
                    break
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for future in done:
                    broken = settle(running.pop(future), future) or broken
        except BaseException:
            # Ctrl-C or a failing report: stop the workers now rather than after their routes end
            for process in list(getattr(pool, "_processes", {}).values()):
                process.terminate()
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def ignore_interrupts() -> None:
    """Worker initializer: Ctrl-C goes to the parent, which stops the workers itself."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
