"""``planrl up`` under faults: a refused setting, a service that keeps crashing, a killed learner."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.services.conftest import REPO, TOY_ENV, UpProcess, wait_until
from tests.services.test_up import descendants


def up_argv(run_dir: Path, endpoint: str, *extra: str) -> list[str]:
    return [sys.executable, "-m", "services.cli", "up", "--run-dir", str(run_dir), "--env-id", TOY_ENV,
            "--port", endpoint.rsplit(":", 1)[1], "--in-process-envs", "--steps", "1000000",
            "--learner", "ppo.samples_per_update=256", "--learner", "ppo.epochs=1", "--learner", "torch_threads=1",
            "--actor", "segment_length=32", "--evaluator", "num_envs=1", "--episodes", "2", *extra]


def run_up(argv: list[str], timeout: float) -> subprocess.CompletedProcess:
    started = time.monotonic()
    done = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=timeout)
    print(f"planrl up ended with {done.returncode} after {time.monotonic() - started:.1f} s")
    return done


def test_a_run_dir_that_is_a_file_is_refused(tmp_path, endpoint):
    (tmp_path / "taken").write_text("")
    done = run_up(up_argv(tmp_path / "taken", endpoint), 30)
    assert done.returncode == 2 and "is a file, not a folder" in done.stderr and "Traceback" not in done.stderr


def test_a_refused_setting_stops_the_run_before_it_starts(tmp_path, endpoint):
    done = run_up(up_argv(tmp_path / "run", endpoint, "--actor", "segmnt_length=64"), 90)
    assert done.returncode == 2, done.stderr
    assert "planrl up: actor: unknown setting(s) segmnt_length" in done.stderr, done.stderr
    assert done.stderr.count("\n") == 1 and not (tmp_path / "run" / "logs").exists(), done.stderr


@pytest.mark.slow
def test_a_service_that_keeps_crashing_stops_the_run(tmp_path, endpoint):
    missing = "tests.toy_envs:PlanRLTest/Missing-v0"
    done = run_up(up_argv(tmp_path / "run", endpoint, "--evaluator", f'env_id="{missing}"', "--max-restarts", "1"), 120)
    assert done.returncode == 1, done.stderr
    assert "evaluator exited with 1" in done.stderr and "restarting in 1 s" in done.stderr, done.stderr
    assert "giving up" in done.stderr and "Missing" in done.stderr, done.stderr


def service_pid(up: subprocess.Popen, service: str) -> int | None:
    for pid in descendants(up.pid):
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"services.cli" in argv and argv[argv.index(b"services.cli") + 1] == service.encode():
            return pid
    return None


@pytest.mark.slow
def test_a_killed_learner_is_restarted_and_resumes(tmp_path, endpoint):
    run_dir = tmp_path / "run"
    learner_log = run_dir / "logs" / "learner.log"
    with UpProcess(up_argv(run_dir, endpoint), run_dir) as up:
        wait_until(lambda: learner_log.exists() and "version 3 " in learner_log.read_text(), 120, "three updates",
                   up.logs)
        os.kill(service_pid(up.process, "learner"), signal.SIGKILL)
        killed = time.monotonic()
        wait_until(lambda: "resumed from" in learner_log.read_text(), 60, "the learner to resume", up.logs)
        resumed = learner_log.read_text().split("resumed from")[1]
        version = int(resumed.split("version ")[1].split(",")[0])
        wait_until(lambda: f"version {version + 1} " in learner_log.read_text().split("resumed from")[1], 60,
                   "an update after the resume", up.logs)
        print(f"learner killed: next update {time.monotonic() - killed:.1f} s later, resumed at version {version}")
        out = up.interrupt()
    assert up.process.returncode == 130, out
    assert "learner was killed by SIGKILL" in out and "restarting in 1 s" in out, out


@pytest.mark.slow
def test_a_killed_evaluator_leaves_no_env_workers_behind(tmp_path, endpoint):
    run_dir = tmp_path / "run"
    argv = [a for a in up_argv(run_dir, endpoint, "--episodes", "200", "--eval-every", "256") if a != "--in-process-envs"]
    argv = [a if a != "num_envs=1" else "num_envs=2" for a in argv]
    evaluator_log = run_dir / "logs" / "evaluator.log"
    with UpProcess(argv, run_dir) as up:
        evaluator = wait_until(lambda: service_pid(up.process, "evaluator"), 60, "the evaluator", up.logs)
        wait_until(lambda: len(descendants(evaluator)) >= 2, 120, "the evaluator's env workers", up.logs)
        time.sleep(8.0)  # workers up and stepping (a worker still starting dies on its own EOF)
        workers = descendants(evaluator)
        os.kill(evaluator, signal.SIGKILL)  # the service alone: its env workers are orphaned
        wait_until(lambda: evaluator_log.read_text().count("evaluator up:") >= 2, 60, "the restarted evaluator",
                   up.logs)
        time.sleep(3.0)
        left = [pid for pid in workers if Path(f"/proc/{pid}").exists()]
        out = up.interrupt()
    assert not left, f"env workers of the killed evaluator still run: {left}"
    assert "BrokenPipe" not in evaluator_log.read_text() and "Traceback" not in evaluator_log.read_text()
    assert "evaluator was killed by SIGKILL" in out, out
