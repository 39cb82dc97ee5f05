"""The child processes of ``planrl up``: started, watched, restarted after a crash, stopped with nothing left.

Each child leads its own process group, so Ctrl-C reaches only ``up`` and a service's env processes
(and SUMO) die with their group. A child that exits is judged by its exit status:

- 0: done (the learner spent its budget) — the caller decides;
- 2 (a setting it refused) or 3 (a fault a restart cannot fix, e.g. checkpoint writes that keep
  failing): no restart, the run stops with the child's last log lines on the terminal;
- anything else, a crash (an exception, ``kill -9``, the OOM killer): what is left of its group is
  killed, and it is restarted after a backoff (1 s, doubling to 30 s) — at most ``max_restarts`` times
  within ``window_s``; one more death inside the window and the run stops, saying so.

A child that hangs (stopped, deadlocked) does not exit: its caller, which watches heartbeats, kills it
with ``kill_hung`` and it is then judged as a crash.
"""

from __future__ import annotations

import collections
import dataclasses
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

from services.lifecycle import EXIT_CONFIG, EXIT_FATAL

GRACE_SECONDS = 15.0


@dataclasses.dataclass(frozen=True)
class RestartPolicy:
    max_restarts: int = 5
    """Restarts of one service allowed within window_s."""
    window_s: float = 600.0
    """Crashes older than this no longer count against max_restarts [s]."""
    first_backoff_s: float = 1.0
    """Wait before the first restart; doubles with each crash inside the window [s]."""
    max_backoff_s: float = 30.0


@dataclasses.dataclass(frozen=True)
class Exit:
    """What ``Services.poll`` reports about a child that exited."""

    name: str
    code: int
    verdict: str
    """"done", "refused" (EXIT_CONFIG/EXIT_FATAL), "restarting" or "gave up"."""
    restart_in: float = 0.0
    crashes: int = 0

    def describe(self) -> str:
        if self.code < 0:
            return f"was killed by {signal.Signals(-self.code).name}"
        return f"exited with {self.code}"


class Services:
    def __init__(self, commands: dict[str, list[str]], log_dir: Path, policy: RestartPolicy = RestartPolicy()) -> None:
        self.commands = commands
        self.log_dir = log_dir
        self.policy = policy
        self.processes: dict[str, subprocess.Popen] = {}
        self.restarts: collections.Counter[str] = collections.Counter()
        self._crashes: dict[str, collections.deque[float]] = {name: collections.deque() for name in commands}
        self._log_start: dict[str, int] = {}
        self._due: dict[str, float] = {}
        self.started_at: dict[str, float] = {}
        """name -> when its current process started (time.monotonic)."""
        log_dir.mkdir(parents=True, exist_ok=True)

    def log_path(self, name: str) -> Path:
        return self.log_dir / f"{name}.log"

    def start(self, name: str) -> None:
        path = self.log_path(name)
        self._log_start[name] = path.stat().st_size if path.exists() else 0
        self.started_at[name] = time.monotonic()
        with path.open("a") as log:
            self.processes[name] = subprocess.Popen(
                self.commands[name], stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                start_new_session=True,
            )

    def log_tail(self, name: str, lines: int = 12) -> str:
        """The last lines its latest incarnation wrote (its error message, or the traceback's end)."""
        try:
            with self.log_path(name).open("rb") as stream:
                stream.seek(self._log_start.get(name, 0))
                text = stream.read().decode(errors="replace")
        except OSError as error:
            return f"(its log {self.log_path(name)} cannot be read: {error.strerror or error})"
        tail = "\n".join(text.rstrip().splitlines()[-lines:])
        if tail:
            return tail
        free = log_space(self.log_dir)
        full = f"; the disk of {self.log_dir} has {free} bytes free, so its lines were lost" if free < LOW_SPACE else ""
        return f"(it wrote nothing to {self.log_path(name)} since it started{full})"

    def poll(self) -> list[Exit]:
        """Children that exited since the last call (each reported once), and due restarts started."""
        now = time.monotonic()
        for name, due in list(self._due.items()):
            if now >= due:
                del self._due[name]
                self.restarts[name] += 1
                self.start(name)
        exits = []
        for name, process in list(self.processes.items()):
            code = process.poll()
            if code is None:
                continue
            del self.processes[name]
            _kill_group(process)  # env processes left by a crash would print BrokenPipe tracebacks
            exits.append(self._judge(name, code, now))
        return exits

    def _judge(self, name: str, code: int, now: float) -> Exit:
        if code == 0:
            return Exit(name, code, "done")
        if code in (EXIT_CONFIG, EXIT_FATAL):
            return Exit(name, code, "refused")
        crashes = self._crashes[name]
        crashes.append(now)
        while crashes and now - crashes[0] > self.policy.window_s:
            crashes.popleft()
        if len(crashes) > self.policy.max_restarts:
            return Exit(name, code, "gave up", crashes=len(crashes))
        wait = min(self.policy.first_backoff_s * 2 ** (len(crashes) - 1), self.policy.max_backoff_s)
        self._due[name] = now + wait
        return Exit(name, code, "restarting", restart_in=wait, crashes=len(crashes))

    def kill_hung(self, name: str) -> None:
        """SIGKILL a child that stopped answering (SIGTERM would wait on a stopped process); the next
        ``poll`` reports it as killed, and it is restarted as after a crash."""
        process = self.processes.get(name)
        if process is not None:
            _kill_group(process)
            try:
                process.wait(5.0)  # reaped before the next look, so it is killed (and said) once
            except subprocess.TimeoutExpired:
                pass

    def restart_now(self, name: str) -> None:
        """Start ``name`` again at once (an actor or evaluator that exited 0 was stopped from outside)."""
        self._due[name] = time.monotonic()

    def stop(self, names: list[str]) -> None:
        """SIGTERM, a grace period, then SIGKILL to each whole process group; nothing survives."""
        for name in names:
            self._due.pop(name, None)
            process = self.processes.get(name)
            if process is not None and process.poll() is None:
                process.terminate()
        deadline = time.monotonic() + GRACE_SECONDS
        for name in names:
            process = self.processes.pop(name, None)
            if process is None:
                continue
            try:
                process.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
            _kill_group(process)
            process.wait()


LOW_SPACE = 64 * 1024
"""Free bytes under which a disk counts as full for log lines [bytes]."""


def log_space(folder: Path) -> int:
    """Free bytes on the disk of ``folder`` (a large number when it cannot be told)."""
    try:
        return shutil.disk_usage(folder).free
    except OSError:
        return 2**62


def _kill_group(process: subprocess.Popen) -> None:
    try:
        os.killpg(process.pid, signal.SIGKILL)  # the service, if still there, and its env processes
    except (ProcessLookupError, PermissionError):
        pass
