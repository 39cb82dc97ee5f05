"""End-to-end throughput of ``planrl up`` with 1, 2 and 4 actors, and the scaling efficiency.

    python benchmarks/bench_up.py                                   # toy BEV env, 20 s windows
    python benchmarks/bench_up.py --env-id PlanRL/Town-v0 --window 60 --actors 1 2 4 8

For each actor count a fresh ``planrl up`` run (router, learner, N actors of one env process each,
evaluator) is started; after every actor has published, the env steps all actors report in their
heartbeats are summed over a ``--window`` of seconds (aggregate actor throughput), next to the steps the
learner consumed. Efficiency = rate(N) / (N x rate(1)). Target (issue 6): within 90 % of linear up to
the core count. The learner and the evaluator share the cores with the actors, so on a small machine
the figure falls below that well before N reaches the core count; say which machine gave the numbers.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from common.wire import keys
from common.wire.codec import decode
from common.wire.schema import Heartbeat, WireError
from common.wire.session import WireConfig, free_tcp_endpoint, open_session

REPO = Path(__file__).resolve().parents[1]
TOY_BEV_ENV = "tests.toy_envs:PlanRLTest/TargetReachBev-v0"


def measure(actors: int, env_id: str, window: float, run_dir: Path) -> tuple[float, float]:
    """(aggregate actor env steps/s, learner env steps/s) of one ``planrl up`` run with ``actors`` actors."""
    port = free_tcp_endpoint().rsplit(":", 1)[1]
    argv = [sys.executable, "-m", "services.cli", "up", "--run", "bench", "--run-dir", str(run_dir),
            "--env-id", env_id, "--actors", str(actors), "--envs-per-actor", "1", "--port", port,
            "--steps", "100000000", "--learner", "ppo.samples_per_update=2048", "--learner", "ppo.epochs=1",
            "--episodes", "1"]
    up = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    latest: dict[str, dict] = {}
    lock = threading.Lock()

    def on_sample(sample) -> None:
        try:
            beat = decode(sample.payload.to_bytes(), Heartbeat)
        except WireError:
            return
        with lock:
            latest[f"{beat.service}/{beat.instance}"] = dict(beat.status)

    def totals() -> tuple[int, int, int]:
        with lock:
            steps = [s.get("env_steps", 0) for name, s in latest.items() if name.startswith("actor/")]
            learner = latest.get("learner/learner", {}).get("env_steps", 0)
        return len([s for s in steps if s > 0]), sum(steps), learner

    try:
        wire = WireConfig(run="bench", mode="client", connect=(f"tcp/127.0.0.1:{port}",), client_wait_s=60)
        with open_session(wire) as session:
            subscriber = session.declare_subscriber(keys.heartbeats("bench"), on_sample)
            deadline = time.monotonic() + 300
            while totals()[0] < actors:
                if time.monotonic() > deadline or up.poll() is not None:
                    raise RuntimeError(f"not all {actors} actors published; see {run_dir / 'logs'}")
                time.sleep(0.2)
            time.sleep(2.0)  # past start-up transients
            _, actor_start, learner_start = totals()
            started = time.monotonic()
            time.sleep(window)
            _, actor_end, learner_end = totals()
            elapsed = time.monotonic() - started
            subscriber.undeclare()
    finally:
        up.send_signal(signal.SIGINT)
        try:
            up.wait(60)
        except subprocess.TimeoutExpired:
            up.kill()
            up.wait()
    return (actor_end - actor_start) / elapsed, (learner_end - learner_start) / elapsed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env-id", default=TOY_BEV_ENV, help=f"env of the actors (default {TOY_BEV_ENV})")
    parser.add_argument("--actors", type=int, nargs="+", default=[1, 2, 4], help="actor counts (default 1 2 4)")
    parser.add_argument("--window", type=float, default=20.0, help="seconds measured per count (default 20)")
    args = parser.parse_args(argv)
    print(f"{os.cpu_count()} CPUs; env {args.env_id}; one env process per actor; window {args.window:.0f} s")
    print(f"{'actors':>6}  {'actor steps/s':>13}  {'learner steps/s':>15}  {'efficiency':>10}")
    base = None
    with tempfile.TemporaryDirectory() as scratch:
        for count in args.actors:
            actor_rate, learner_rate = measure(count, args.env_id, args.window, Path(scratch) / f"up{count}")
            base = base or actor_rate / count
            print(f"{count:>6}  {actor_rate:>13.0f}  {learner_rate:>15.0f}  {actor_rate / (count * base):>10.0%}",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
