"""The learner under faults, as real processes: SIGTERM inside a long update, a resume that keeps the
episode statistics, and a checkpoint folder that fills up or turns read-only."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time

import pytest

from tests.services.conftest import TINY_PPO, TOY_ENV, Watcher, wait_until

RUN = "learnerfaults"


def sets(*pairs: str) -> list[str]:
    return [argument for pair in pairs for argument in ("--set", pair)]


def learner_argv(endpoint: str, run_dir, *settings: str) -> list[str]:
    wire = ["--run", RUN, "--mode", "client", "--connect", endpoint]
    return ["learner", *wire, *sets(f'env_id="{TOY_ENV}"', f'run_dir="{run_dir}"', "torch_threads=1", *settings)]


def actor_argv(endpoint: str) -> list[str]:
    wire = ["--run", RUN, "--mode", "client", "--connect", endpoint]
    return ["actor", *wire, *sets('actor_id="actor-0"', f'env_id="{TOY_ENV}"', "in_process=true",
                                  "segment_length=32", "num_envs=2")]


@pytest.mark.slow
def test_sigterm_inside_a_long_update_stops_within_seconds(services, endpoint, tmp_path):
    # 256 samples in minibatches of 16 for 4000 epochs: an update of minutes on the toy policy.
    long_update = ["ppo.samples_per_update=256", "ppo.minibatch_size=16", "ppo.epochs=4000", "ppo.target_kl=0.0"]
    services.start("router", ["router", "--listen", endpoint])
    learner = services.start("learner", learner_argv(endpoint, tmp_path, *long_update))
    services.start("actor-0", actor_argv(endpoint))
    watcher = Watcher(RUN, endpoint)
    try:
        wait_until(lambda: watcher.status("learner/learner").get("phase") == "learning", 60, "an update to start",
                   services.logs)
        time.sleep(1.0)
        learner.send_signal(signal.SIGTERM)
        started = time.monotonic()
        learner.wait(30)
        took = time.monotonic() - started
    finally:
        watcher.close()
    log = services.log("learner")
    assert learner.returncode == 0, log
    print(f"SIGTERM inside an update: stopped after {took:.1f} s")
    assert took < 8, f"the learner took {took:.1f} s to stop\n{log}"
    assert "that update is dropped" in log and "learner stopped (SIGTERM)" in log, log
    assert sorted(p.name for p in (tmp_path / "checkpoints").glob("*.pt")) == ["checkpoint_000000000.pt"]


@pytest.mark.slow
def test_a_resumed_learner_reports_the_recent_returns(services, endpoint, tmp_path):
    services.start("router", ["router", "--listen", endpoint])
    learner = services.start("learner", learner_argv(endpoint, tmp_path, *TINY_PPO))
    services.start("actor-0", actor_argv(endpoint))
    watcher = Watcher(RUN, endpoint)
    status = lambda: watcher.status("learner/learner")  # noqa: E731
    try:
        wait_until(lambda: status().get("version", 0) >= 2 and status().get("episode_return", 0.0) != 0.0, 60,
                   "two updates with finished episodes", services.logs)
        services.kill9("actor-0")
        time.sleep(1.5)  # a last update may still be running: take the figure it ended with
        before = status()
        learner.send_signal(signal.SIGTERM)
        learner.wait(30)
        watcher.latest.clear()
        services.start("learner", learner_argv(endpoint, tmp_path, *TINY_PPO))
        after = wait_until(status, 60, "the resumed learner's heartbeat", services.logs)
    finally:
        watcher.close()
    assert after["version"] == before["version"], services.log("learner")
    assert after["episode_return"] == pytest.approx(before["episode_return"])


def in_small_tmpfs(folder) -> list[str]:
    """A command prefix: run in a mount namespace of its own with an 8 MiB tmpfs on ``folder``."""
    script = f'mkdir -p "{folder}" && mount -t tmpfs -o size=8m planrl-test "{folder}" && exec "$@"'
    return ["unshare", "--mount", "--propagation", "private", "sh", "-c", script, "sh"]


def inside(process: subprocess.Popen, *command: str) -> subprocess.CompletedProcess:
    return subprocess.run(["nsenter", "-t", str(process.pid), "-m", *command], capture_output=True, text=True)


@pytest.mark.slow
def test_a_full_then_read_only_checkpoint_folder(services, endpoint, tmp_path):
    if os.geteuid() != 0 or not shutil.which("unshare") or not shutil.which("nsenter"):
        pytest.skip("a private tmpfs needs root, unshare and nsenter")
    probe = subprocess.run([*in_small_tmpfs(tmp_path / "probe"), "true"], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs in a mount namespace here: {probe.stderr.strip()}")
    checkpoints = tmp_path / "checkpoints"
    services.start("router", ["router", "--listen", endpoint])
    learner = services.start("learner", learner_argv(endpoint, tmp_path, *TINY_PPO, "keep_checkpoints=2", "max_checkpoint_failures=20"),
                             prefix=in_small_tmpfs(checkpoints))
    services.start("actor-0", actor_argv(endpoint))
    watcher = Watcher(RUN, endpoint)
    status = lambda: watcher.status("learner/learner")  # noqa: E731
    try:
        wait_until(lambda: status().get("version", 0) >= 2, 60, "two updates", services.logs)
        # Disk full: writes fail, training goes on, the older checkpoints stay.
        inside(learner, "dd", "if=/dev/zero", f"of={checkpoints}/filler", "bs=64k")
        wait_until(lambda: status().get("checkpoint_failures", 0) >= 1, 60, "a failed write", services.logs)
        version = status()["version"]
        wait_until(lambda: status()["version"] > version, 60, "an update after the failed write", services.logs)
        assert "No space left on device" in services.log("learner")
        assert "Traceback" not in services.log("learner")
        # Space again: the next write succeeds and the failure count is reset.
        inside(learner, "rm", f"{checkpoints}/filler")
        wait_until(lambda: status().get("checkpoint_failures", 1) == 0, 60, "a good write again", services.logs)
        kept = inside(learner, "ls", str(checkpoints)).stdout.split()
        assert len([name for name in kept if name.endswith(".pt")]) == 2, kept
        # Read-only for good: the learner stops, saying where and why, with exit status 3.
        inside(learner, "mount", "-o", "remount,ro", str(checkpoints))
        learner.wait(60)
    finally:
        watcher.close()
    log = services.log("learner")
    assert learner.returncode == 3, log
    assert "Read-only file system" in log and "20 checkpoint writes in a row failed" in log
    assert "Traceback" not in log


@pytest.mark.slow
def test_resuming_with_other_ppo_settings_is_refused_not_crashed(services, endpoint, tmp_path):
    from common.policy import Policy, PolicyConfig
    from common.ppo.checkpoint import save_checkpoint
    from common.ppo.update import Learner, PpoConfig
    from common.ppo.vector_env import EnvFactory

    probe = EnvFactory(TOY_ENV)()
    policy = Policy.build(PolicyConfig(), probe.observation_space, probe.action_space)
    probe.close()
    save_checkpoint(tmp_path / "checkpoints", Learner(policy, PpoConfig(), "cpu"))
    learner = services.start("learner", learner_argv(endpoint, tmp_path, "ppo.epochs=1"))
    learner.wait(60)
    log = services.log("learner")
    assert learner.returncode == 2 and "cannot resume from" in log and "Traceback" not in log, log


@pytest.mark.slow
def test_a_full_run_folder_stops_the_learner_with_exit_3_not_a_crash(services, endpoint, tmp_path):
    if os.geteuid() != 0 or not shutil.which("unshare") or not shutil.which("nsenter"):
        pytest.skip("a private tmpfs needs root, unshare and nsenter")
    run_dir = tmp_path / "run"
    probe = subprocess.run([*in_small_tmpfs(tmp_path / "probe"), "true"], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs in a mount namespace here: {probe.stderr.strip()}")
    services.start("router", ["router", "--listen", endpoint])
    # TensorBoard files, progress.csv and checkpoints all on the one small disk.
    learner = services.start("learner", learner_argv(endpoint, run_dir, *TINY_PPO), prefix=in_small_tmpfs(run_dir))
    services.start("actor-0", actor_argv(endpoint))
    watcher = Watcher(RUN, endpoint)
    try:
        wait_until(lambda: watcher.status("learner/learner").get("version", 0) >= 2, 60, "two updates", services.logs)
        inside(learner, "dd", "if=/dev/zero", f"of={run_dir}/filler", "bs=64k")
        learner.wait(90)
    finally:
        watcher.close()
    log = services.log("learner")
    assert learner.returncode == 3, log
    assert "3 checkpoint writes in a row failed" in log and "Traceback" not in log, log
