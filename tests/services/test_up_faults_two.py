"""``planrl up`` under faults, round two: a killed router, a hung learner, a hung actor, two runs in one
folder, a refused resume that must not leave its run.toml behind. Real processes on loopback."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import time
from pathlib import Path

import pytest

from tests.services.conftest import TOY_ENV, UpProcess, wait_until
from tests.services.test_learner_faults import in_small_tmpfs, inside
from tests.services.test_up_faults import run_up, service_pid, up_argv


def versions(log: Path) -> list[int]:
    """The versions a learner log reports, in order (restarts start again from their resume point)."""
    return [int(found) for found in re.findall(r"version (\d+)  env steps", log.read_text())] if log.exists() else []


def newest_version(log: Path) -> int:
    found = versions(log)
    return found[-1] if found else -1


@pytest.mark.slow
def test_a_second_up_on_one_run_folder_is_refused_naming_the_first(tmp_path, endpoint):
    run_dir = tmp_path / "run"
    with UpProcess(up_argv(run_dir, endpoint), run_dir) as first:
        wait_until(lambda: (run_dir / "up.lock").exists() and (run_dir / "up.lock").read_text(), 60, "the lock")
        port = int(endpoint.rsplit(":", 1)[1])
        other = f"tcp/127.0.0.1:{port + 1 if port < 65535 else port - 1}"
        second = run_up(up_argv(run_dir, other), 60)
        first.interrupt()
    assert second.returncode == 2, second.stderr
    assert f"is in use by planrl up (pid {first.process.pid}, router {endpoint}" in second.stderr, second.stderr
    assert "Traceback" not in second.stderr and second.stderr.count("\n") == 1, second.stderr


@pytest.mark.slow
def test_a_refused_resume_leaves_no_run_toml_behind(tmp_path, endpoint):
    from common.policy import Policy, PolicyConfig
    from common.ppo.checkpoint import save_checkpoint
    from common.ppo.update import Learner, PpoConfig
    from common.ppo.vector_env import EnvFactory

    run_dir = tmp_path / "run"
    probe = EnvFactory(TOY_ENV)()
    policy = Policy.build(PolicyConfig(), probe.observation_space, probe.action_space)
    probe.close()
    save_checkpoint(run_dir / "checkpoints", Learner(policy, PpoConfig(epochs=7), "cpu"))
    done = run_up(up_argv(run_dir, endpoint), 120)  # its checkpoint holds other PPO settings: refused
    assert done.returncode == 2 and "learner refused its settings" in done.stderr, done.stderr
    assert not (run_dir / "run.toml").exists()


@pytest.mark.slow
def test_a_killed_router_is_restarted_and_the_run_goes_on(tmp_path, endpoint):
    run_dir = tmp_path / "run"
    learner_log = run_dir / "logs" / "learner.log"
    with UpProcess(up_argv(run_dir, endpoint), run_dir) as up:
        wait_until(lambda: newest_version(learner_log) >= 2, 120, "two updates", up.logs)
        os.kill(service_pid(up.process, "router"), signal.SIGKILL)
        killed, at = time.monotonic(), newest_version(learner_log)
        wait_until(lambda: newest_version(learner_log) >= at + 2, 90, "two updates after the router's restart",
                   up.logs)
        print(f"router killed at version {at}: version {at + 2} {time.monotonic() - killed:.1f} s later")
        assert up.process.poll() is None, up.logs()
        out = up.interrupt()
    assert up.process.returncode == 130, out
    assert "router was killed by SIGKILL" in out and "restarting in 1 s" in out, out
    assert "resumed from" not in learner_log.read_text()  # the learner itself never stopped


@pytest.mark.slow
def test_a_hung_learner_is_said_killed_and_restarted(tmp_path, endpoint):
    run_dir = tmp_path / "run"
    learner_log = run_dir / "logs" / "learner.log"
    with UpProcess(up_argv(run_dir, endpoint, "--heartbeat-timeout", "5"), run_dir) as up:
        wait_until(lambda: newest_version(learner_log) >= 2, 120, "two updates", up.logs)
        learner = service_pid(up.process, "learner")
        os.kill(learner, signal.SIGSTOP)
        hung, at = time.monotonic(), newest_version(learner_log)
        try:
            wait_until(lambda: "resumed from" in learner_log.read_text(), 60, "the learner's restart", up.logs)
            wait_until(lambda: newest_version(learner_log) > at, 60, "an update after the restart", up.logs)
        finally:
            if Path(f"/proc/{learner}").exists():
                os.kill(learner, signal.SIGCONT)
        print(f"learner hung at version {at}: version {newest_version(learner_log)} {time.monotonic() - hung:.1f} s "
              f"later")
        out = up.interrupt()
    assert "learner sent no heartbeat for " in out and "learner was killed by SIGKILL" in out, out
    assert "learner sent no heartbeat for " in learner_log.read_text()


@pytest.mark.slow
def test_a_hung_actor_costs_no_stall(tmp_path, endpoint):
    run_dir = tmp_path / "run"
    learner_log = run_dir / "logs" / "learner.log"
    argv = up_argv(run_dir, endpoint, "--actors", "2", "--heartbeat-timeout", "600")
    with UpProcess(argv, run_dir) as up:
        wait_until(lambda: newest_version(learner_log) >= 2, 120, "two updates", up.logs)
        actor = wait_until(lambda: service_pid(up.process, "actor"), 10, "an actor")
        os.kill(actor, signal.SIGSTOP)
        hung, at = time.monotonic(), newest_version(learner_log)
        try:
            # Without a share sized by the actors alive, the other one waits 120 s for each version.
            wait_until(lambda: newest_version(learner_log) >= at + 3, 60, "three updates with one actor hung",
                       up.logs)
            took = time.monotonic() - hung
        finally:
            os.kill(actor, signal.SIGCONT)
        print(f"actor hung at version {at}: version {at + 3} {took:.1f} s later")
        up.interrupt()
    assert took < 60


@pytest.mark.slow
def test_a_full_log_disk_is_said_once(tmp_path, endpoint):
    if os.geteuid() != 0 or not shutil.which("unshare") or not shutil.which("nsenter"):
        pytest.skip("a private tmpfs needs root, unshare and nsenter")
    logs = tmp_path / "run" / "logs"
    probe = subprocess.run([*in_small_tmpfs(tmp_path / "probe"), "true"], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs in a mount namespace here: {probe.stderr.strip()}")
    with UpProcess([*in_small_tmpfs(logs), *up_argv(tmp_path / "run", endpoint)], tmp_path / "run") as up:
        learner_log = lambda: inside(up.process, "cat", str(logs / "learner.log")).stdout  # noqa: E731
        wait_until(lambda: "version 1 " in learner_log(), 120, "an update")
        inside(up.process, "dd", "if=/dev/zero", f"of={logs}/filler", "bs=64k")
        time.sleep(6.0)  # up looks at the disk every 2 s: three looks at a full disk
        out = up.interrupt()
    assert out.count("is full") == 1 and f"the disk of {logs} is full" in out, out
