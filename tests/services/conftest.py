"""Fixtures for the service tests: real service processes on 127.0.0.1 and a zenoh watcher of a run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import zenoh

from common.ppo.segment import Segment
from common.wire import keys
from common.wire.codec import decode
from common.wire.schema import Heartbeat, WireError
from common.wire.session import Stream, WireConfig, declare_publisher, free_tcp_endpoint, open_session

REPO = Path(__file__).resolve().parents[2]
TOY_ENV = "tests.toy_envs:PlanRLTest/TargetReach-v0"
CRASHING_ENV = "tests.services.crashing_env:PlanRLTest/CrashingTargetReach-v0"
TINY_PPO = ["ppo.samples_per_update=256", "ppo.epochs=1", "ppo.minibatch_size=128", "ppo.learning_rate=3e-4"]


def toy_segment(policy_version: int = 0, actor_id: str = "test", steps: int = 4) -> Segment:
    """A valid segment of TOY_ENV's spaces, for tests that publish rollouts themselves."""
    return Segment(
        observations={"obs": np.zeros((steps, 4), np.float32)},
        unit_actions=np.full((steps, 2), 0.5, np.float32),
        log_probs=np.zeros(steps, np.float32), values=np.zeros(steps, np.float32),
        rewards=np.zeros(steps, np.float32), terminated=np.zeros(steps, bool), truncated=np.zeros(steps, bool),
        events=np.zeros(steps, np.int8), truncation_values=np.zeros(steps, np.float32),
        bootstrap_value=0.0, policy_version=policy_version, actor_id=actor_id, env_index=0, sequence=0,
    )


def wait_until(condition: Callable[[], object], timeout: float, what: str, logs: Callable[[], str] = lambda: ""):
    """Poll ``condition`` until truthy (returned) or fail after ``timeout`` s saying what was awaited."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}\n{logs()}")


class UpProcess:
    """``planrl up`` started by a test: its service logs for failure messages, and Ctrl-C to end it.

        with UpProcess(argv, run_dir) as up:
            wait_until(..., up.logs)
            out = up.interrupt()
    """

    def __init__(self, argv: list[str], run_dir: Path) -> None:
        self.run_dir = run_dir
        self.process = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def logs(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.read_text()[-2000:]}" for p in sorted((self.run_dir / "logs").glob("*.log")))

    def interrupt(self, timeout: float = 60) -> str:
        """Ctrl-C, as a user stops a run; its whole output once every process has stopped."""
        self.process.send_signal(signal.SIGINT)
        out, _ = self.process.communicate(timeout=timeout)
        return out

    def __enter__(self) -> UpProcess:
        return self

    def __exit__(self, *exc_info: object) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()


class Services:
    """Service processes of one test, each in its own process group; all killed at teardown."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.processes: dict[str, subprocess.Popen] = {}

    def start(self, name: str, argv: list[str], prefix: list[str] = ()) -> subprocess.Popen:
        log = (self.directory / f"{name}.log").open("a")
        process = subprocess.Popen(
            [*prefix, sys.executable, "-m", "services.cli", *argv], cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        log.close()
        self.processes[name] = process
        return process

    def kill9(self, name: str) -> None:
        process = self.processes[name]
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(10)

    def log(self, name: str) -> str:
        path = self.directory / f"{name}.log"
        return path.read_text() if path.exists() else ""

    def logs(self) -> str:
        return "\n".join(f"----- {name}\n{self.log(name)[-3000:]}" for name in self.processes)

    def stop_all(self) -> None:
        for process in self.processes.values():
            if process.poll() is None:
                process.terminate()
        for process in self.processes.values():
            try:
                process.wait(10)
            except subprocess.TimeoutExpired:
                pass
            try:
                os.killpg(process.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
            process.wait()


class Watcher:
    """A zenoh client of the run's router that keeps the newest heartbeat of every service instance."""

    def __init__(self, run: str, endpoint: str) -> None:
        self.run = run
        self.session = open_session(WireConfig(run=run, mode="client", connect=(endpoint,), client_wait_s=30.0))
        self.latest: dict[str, Heartbeat] = {}
        self._lock = threading.Lock()
        self._subscriber = self.session.declare_subscriber(keys.heartbeats(run), self._on_sample)

    def _on_sample(self, sample) -> None:
        try:
            beat = decode(sample.payload.to_bytes(), Heartbeat)
        except WireError:
            return
        with self._lock:
            self.latest[f"{beat.service}/{beat.instance}"] = beat

    def status(self, instance: str) -> dict:
        with self._lock:
            beat = self.latest.get(instance)
        return dict(beat.status) if beat is not None else {}

    def publisher(self, key: str, stream: Stream, timeout: float = 30.0) -> zenoh.Publisher:
        """A publisher on ``key`` once the router has matched it with a subscriber.

        A client drops what it puts before the router's answer about subscribers arrives, so a
        test's one-shot burst right after declaring would be lost on a slow machine.
        """
        publisher = declare_publisher(self.session, key, stream)
        wait_until(lambda: publisher.matching_status.matching, timeout, f"a subscriber of {key}")
        return publisher

    def close(self) -> None:
        self._subscriber.undeclare()
        self.session.close()


@pytest.fixture
def services(tmp_path):
    group = Services(tmp_path)
    yield group
    group.stop_all()


@pytest.fixture
def endpoint() -> str:
    return free_tcp_endpoint()
