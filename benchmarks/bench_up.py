"""End-to-end throughput of ``planrl up`` per preset: env steps/s collected and learned, and the share learned.

    python -m benchmarks.bench_up                                    # small vs compact, 1 actor x 2 envs
    python -m benchmarks.bench_up --presets paper compact --window 900
    python -m benchmarks.bench_up --env-id tests.toy_envs:PlanRLTest/TargetReachBev-v0 --presets compact \
        --actors 1 2 4 --envs-per-actor 1 --schedule fast                     # actor scaling (issue 6)

For each preset and actor count a fresh ``planrl up`` run (router, learner, actors, evaluator) is started
with the preset's own schedule ("--schedule fast": 2048 samples and one epoch per update, to study actor
scaling). The learner's heartbeats give the moments its learned env-step count changes (an update
ended); from the first such moment, after ``--window`` seconds the next one closes the interval. Over
it: learned env steps/s (end to end: collection, batching, the update and weight publication), the
env steps all actors collected per second, and the share of the collected experience that was learned
(the rest went stale or surplus while the learner was busy). Actor efficiency = rate(N) / (N x rate(1)).
Under each row, where the CPU went over the same interval: each service's CPU time (Linux /proc; the
processes a service started, its env processes, apart) per learned env step and as a share of one core.
Presets run one after the other, so a busy neighbour does not hit them alike: rerun and compare ratios.
The issue's target on 2 cores: compact >= 150 learned env steps/s on PlanRL/Town-v0.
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
SERVICES = ("learner", "actor", "evaluator", "router")
CHILDREN = "'s env processes"
"""What a service's own processes are counted as (the actor's and the evaluator's env processes)."""
CLOCK_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 0.01


def cpu_by_service(root: int) -> dict[str, float]:
    """CPU seconds so far of ``root``'s process tree, by the service each process belongs to ("up" for
    root itself, "actor's env processes" for what an actor started); {} where /proc cannot be read."""
    spent: dict[str, float] = {}
    todo = [(root, "up")]
    while todo:
        pid, owner = todo.pop()
        try:
            command = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            children = [int(child) for task in Path(f"/proc/{pid}/task").iterdir()
                        for child in (task / "children").read_text().split()]
        except (OSError, ValueError, IndexError):
            continue  # gone meanwhile, or no /proc
        service = next((name for name in SERVICES if f"services.cli {name}" in command), None)
        role = service or owner
        # fields after the command name: utime and stime are the 12th and 13th
        spent[role] = spent.get(role, 0.0) + (int(fields[11]) + int(fields[12])) * CLOCK_TICK_S
        todo += [(child, service + CHILDREN if service else role) for child in children]
    return spent


def measure(preset: str, actors: int, args: argparse.Namespace, run_dir: Path) -> dict[str, float]:
    """Learned and collected env steps/s of one ``planrl up`` run, between two update ends."""
    port = free_tcp_endpoint().rsplit(":", 1)[1]
    argv = [sys.executable, "-m", "services.cli", "up", "--run", "bench", "--run-dir", str(run_dir),
            "--env-id", args.env_id, "--actors", str(actors), "--envs-per-actor", str(args.envs_per_actor),
            "--port", port, "--steps", "100000000", "--episodes", "1", "--preset", preset]
    if args.schedule == "fast":
        argv += ["--learner", "ppo.samples_per_update=2048", "--learner", "ppo.epochs=1"]
    argv += [arg for setting in args.set for arg in ("--set", setting)]
    up = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    latest: dict[str, dict] = {}
    changes: list[tuple[float, int, int, dict[str, float]]] = []
    """(time, learned env steps, collected env steps, CPU seconds by service) whenever the learned count
    changed."""
    lock = threading.Lock()

    def on_sample(sample) -> None:
        try:
            beat = decode(sample.payload.to_bytes(), Heartbeat)
        except WireError:
            return
        with lock:
            latest[f"{beat.service}/{beat.instance}"] = dict(beat.status)
            learned = int(latest.get("learner/learner", {}).get("env_steps", 0))
            if learned and (not changes or learned != changes[-1][1]):
                collected = sum(int(s.get("env_steps", 0)) for n, s in latest.items() if n.startswith("actor/"))
                changes.append((time.monotonic(), learned, collected, cpu_by_service(up.pid)))

    def wait_for(condition, seconds: float, what: str) -> None:
        deadline = time.monotonic() + seconds
        while not condition():
            if time.monotonic() > deadline or up.poll() is not None:
                raise RuntimeError(f"{preset}: {what} did not happen; see {run_dir / 'logs'}")
            time.sleep(0.2)

    try:
        wire = WireConfig(run="bench", mode="client", connect=(f"tcp/127.0.0.1:{port}",), client_wait_s=60)
        with open_session(wire) as session:
            subscriber = session.declare_subscriber(keys.heartbeats("bench"), on_sample)
            # the first update ends the start-up (processes, towns, the first collection)
            wait_for(lambda: len(changes) >= 1, args.start_timeout, "a first update")
            with lock:
                first = changes[0]
            time.sleep(args.window)
            with lock:
                seen = len(changes)
            wait_for(lambda: len(changes) > seen, args.start_timeout, "an update after the window")
            with lock:
                last = changes[-1]
            subscriber.undeclare()
    finally:
        up.send_signal(signal.SIGINT)
        try:
            up.wait(60)
        except subprocess.TimeoutExpired:
            up.kill()
            up.wait()
    elapsed = last[0] - first[0]
    learned, collected = (last[1] - first[1]) / elapsed, (last[2] - first[2]) / elapsed
    steps = last[1] - first[1]
    cpu = {role: seconds - first[3].get(role, 0.0) for role, seconds in last[3].items()}
    return {"learned": learned, "collected": collected, "share": learned / collected if collected else 0.0,
            "seconds": elapsed, "cpu_ms_per_step": {role: 1e3 * value / steps for role, value in cpu.items()},
            "cores": {role: value / elapsed for role, value in cpu.items()}}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env-id", default="PlanRL/Town-v0", help="env of the actors (default PlanRL/Town-v0)")
    parser.add_argument("--presets", nargs="+", default=["small", "compact"],
                        help="presets to compare (default: small, the earlier CPU default, and compact)")
    parser.add_argument("--actors", type=int, nargs="+", default=[1], help="actor counts (default 1)")
    parser.add_argument("--envs-per-actor", type=int, default=2, help="env processes per actor (default 2)")
    parser.add_argument("--schedule", choices=("preset", "fast"), default="preset",
                        help="each preset's own PPO schedule, or 2048 samples x 1 epoch (default preset)")
    parser.add_argument("--window", type=float, default=120.0, help="least seconds measured per run (default 120)")
    parser.add_argument("--start-timeout", type=float, default=900.0,
                        help="longest wait for an update to end [s] (default 900)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a run setting for every planrl up started, e.g. learner.torch_threads=1 (repeatable)")
    args = parser.parse_args(argv)
    print(f"{os.cpu_count()} CPUs; env {args.env_id}; {args.envs_per_actor} env processes per actor; "
          f"schedule {args.schedule}; window {args.window:.0f} s{''.join(f'; {s}' for s in args.set)}")
    print(f"{'preset':>8}  {'actors':>6}  {'learned steps/s':>15}  {'collected steps/s':>17}  {'learned share':>13}  "
          f"{'vs first':>8}  {'efficiency':>10}  {'measured s':>10}")
    first = None
    with tempfile.TemporaryDirectory() as scratch:
        for preset in args.presets:
            base = None
            for count in args.actors:
                result = measure(preset, count, args, Path(scratch) / f"{preset}{count}")
                first = first or result["learned"]
                base = base or result["collected"] / count
                print(f"{preset:>8}  {count:>6}  {result['learned']:>15.0f}  {result['collected']:>17.0f}  "
                      f"{result['share']:>13.0%}  {result['learned'] / first:>7.2f}x  "
                      f"{result['collected'] / (count * base):>10.0%}  {result['seconds']:>10.0f}", flush=True)
                if result["cpu_ms_per_step"]:
                    largest_first = sorted(result["cpu_ms_per_step"].items(), key=lambda item: -item[1])
                    shares = ", ".join(f"{role} {ms:.2f} ms ({result['cores'][role]:.0%})" for role, ms in largest_first)
                    print(f"{'':>18}CPU per learned env step (share of a core): {shares}; in all "
                          f"{sum(result['cpu_ms_per_step'].values()):.2f} ms, {sum(result['cores'].values()):.2f} "
                          "cores", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
