"""Faults of ``planrl up`` on the toy env: the time a run takes to recover from each, and the work it loses.

    python3 benchmarks/bench_faults.py --repo . --fault router_kill
    python3 benchmarks/bench_faults.py --repo /tmp/main-ref --fault all     # the same faults on other code

Each fault runs one ``planrl up`` (toy env, envs in process, 256 samples per update) from ``--repo``, waits
for three updates, does the fault, then watches the learner's log for ``--watch`` seconds. It prints, per
fault, what became of the run (going on, or up's exit status), the seconds from the fault to the next
update ("recover"), and the versions lost (the version at the fault minus the one the learner went on
from; a resume from an older checkpoint loses the updates after it).

Faults: router_kill (kill -9 of the router), learner_hang (SIGSTOP of the learner for --hang s),
actor_hang (SIGSTOP of one of two actors for --hang s; recover: seconds to three more updates),
corrupt_checkpoint (the newest checkpoint overwritten with random bytes, then kill -9 of the learner),
long_rollout, extreme_rewards, duplicate_rollout, extreme_return (one forged rollout each on the run's
router: 100000 steps; rewards of 3e38; one valid rollout twice; two episode returns of 1e308, whose mean overflows).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

TOY_ENV = "tests.toy_envs:PlanRLTest/TargetReach-v0"
FAULTS = ("router_kill", "learner_hang", "actor_hang", "corrupt_checkpoint", "long_rollout", "extreme_rewards",
          "duplicate_rollout", "extreme_return")


def versions(log: Path) -> list[int]:
    return [int(v) for v in re.findall(r"version (\d+)  env steps", log.read_text())] if log.exists() else []


def service_pids(up: subprocess.Popen, service: str) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            argv = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"services.cli" in argv and argv[argv.index(b"services.cli") + 1] == service.encode() \
                and b"--exit-with-parent" in argv:
            found.append(int(entry.name))
    return sorted(found)


def wait_for(condition, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.1)
    return False


def forged_rollouts(fault: str, port: int) -> None:
    """Publish the fault's rollout(s) on the run's router, as any zenoh client could."""
    from common.ppo.segment import Segment
    from common.wire import keys
    from common.wire.codec import encode
    from common.wire.session import WireConfig, declare_publisher, open_session

    steps = 100_000 if fault == "long_rollout" else 32
    segment = Segment(observations={"obs": np.zeros((steps, 4), np.float32)},
                      unit_actions=np.full((steps, 2), 0.5, np.float32), log_probs=np.zeros(steps, np.float32),
                      values=np.zeros(steps, np.float32), rewards=np.zeros(steps, np.float32),
                      terminated=np.zeros(steps, bool), truncated=np.zeros(steps, bool),
                      events=np.zeros(steps, np.int8), truncation_values=np.zeros(steps, np.float32),
                      bootstrap_value=0.0, policy_version=0, actor_id="mallory", env_index=0, sequence=0)
    if fault == "extreme_rewards":
        segment.rewards[:] = 3e38  # finite in float32; the returns overflow
    if fault == "extreme_return":
        segment = dataclasses.replace(segment, episode_returns=np.array([1e308, 1e308]), episode_lengths=np.array([5, 5]))
    wire = WireConfig(run="default", mode="client", connect=(f"tcp/127.0.0.1:{port}",))
    with open_session(wire) as session:
        publisher = declare_publisher(session, keys.rollout("default", "mallory"), "experience")
        # Tagged with each version the learner may hold next, so one of them is fresh when it arrives.
        for version in range(0, 40):
            forged = dataclasses.replace(segment, policy_version=version, sequence=version)
            for _ in range(2 if fault == "duplicate_rollout" else 1):
                publisher.put(encode(forged))
        time.sleep(1.0)


def run_fault(repo: Path, fault: str, run_dir: Path, port: int, hang: float, watch: float) -> str:
    log = run_dir / "logs" / "learner.log"
    argv = [sys.executable, "-m", "services.cli", "up", "--run-dir", str(run_dir), "--env-id", TOY_ENV,
            "--port", str(port), "--in-process-envs", "--steps", "1000000", "--learner", "ppo.samples_per_update=256",
            "--learner", "ppo.epochs=1", "--learner", "torch_threads=1", "--actor", "segment_length=32",
            "--evaluator", "num_envs=1", "--episodes", "2", "--eval-every", "1000000"]
    if fault == "actor_hang":
        argv += ["--actors", "2"]
    env = {**os.environ, "PYTHONPATH": str(repo)}
    up = subprocess.Popen(argv, cwd=repo, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        if not wait_for(lambda: len(versions(log)) >= 3, 180):
            return "never reached three updates"
        at = versions(log)[-1]
        start_count = len(versions(log))
        stopped: list[int] = []
        started = time.monotonic()
        if fault == "router_kill":
            os.kill(service_pids(up, "router")[0], signal.SIGKILL)
        elif fault in ("learner_hang", "actor_hang"):
            stopped = service_pids(up, "learner" if fault == "learner_hang" else "actor")[:1]
            os.kill(stopped[0], signal.SIGSTOP)
        elif fault == "corrupt_checkpoint":
            newest = sorted((run_dir / "checkpoints").glob("checkpoint_*.pt"))[-1]
            newest.write_bytes(np.random.default_rng(29).bytes(newest.stat().st_size))
            os.kill(service_pids(up, "learner")[0], signal.SIGKILL)
        else:
            forged_rollouts(fault, port)
        needed = 3 if fault == "actor_hang" else 1

        def recovered() -> bool:
            if up.poll() is not None:
                return True
            if fault in ("learner_hang", "actor_hang") and stopped and time.monotonic() - started > hang:
                for pid in stopped:
                    try:
                        os.kill(pid, signal.SIGCONT)
                    except ProcessLookupError:
                        pass
                stopped.clear()
            return len(versions(log)) >= start_count + needed

        wait_for(recovered, watch)
        took = time.monotonic() - started
        for pid in stopped:
            try:
                os.kill(pid, signal.SIGCONT)
            except ProcessLookupError:
                pass
        if up.poll() is not None:
            out = up.stdout.read()
            return f"up exited {up.returncode} {took:.1f} s after the fault; last lines: {out.strip().splitlines()[-2:]}"
        later = versions(log)[start_count:]
        if len(later) < needed:
            return f"no update within {watch:.0f} s of the fault (version {at})"
        resumed = re.findall(r"resumed from .*?: version (\d+)", log.read_text())
        lost = at - int(resumed[-1]) if resumed and fault in ("corrupt_checkpoint", "learner_hang") else 0
        steps = re.findall(r"version \d+  env steps (\d+)", log.read_text())
        return (f"run goes on: recover {took:.1f} s, versions lost {lost}, version {at} -> {later[-1]}, "
                f"env steps now {steps[-1]}, learner restarts {log.read_text().count('learner up:') - 1}")
    finally:
        if up.poll() is None:
            up.send_signal(signal.SIGINT)
            try:
                up.wait(60)
            except subprocess.TimeoutExpired:
                up.kill()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repo", type=Path, default=Path("."), help="checkout whose planrl up runs")
    parser.add_argument("--fault", default="all", choices=("all", *FAULTS))
    parser.add_argument("--port", type=int, default=7631)
    parser.add_argument("--hang", type=float, default=60.0, help="how long a hung service stays stopped [s]")
    parser.add_argument("--watch", type=float, default=120.0, help="how long to wait for a recovery [s]")
    parser.add_argument("--run-root", type=Path, default=Path("/tmp/bench_faults"))
    args = parser.parse_args()
    repo = args.repo.resolve()
    for fault in FAULTS if args.fault == "all" else (args.fault,):
        run_dir = args.run_root / f"{repo.name}-{fault}-{os.getpid()}"
        print(f"{fault:20s} {run_fault(repo, fault, run_dir, args.port, args.hang, args.watch)}", flush=True)


if __name__ == "__main__":
    main()
