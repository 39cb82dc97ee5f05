"""The evaluator's time to score one checkpoint: new env processes per checkpoint vs a kept pool, and a
lead evaluator with helpers over zenoh.

    python -m benchmarks.bench_evaluator --policy models/planrl-compact.pt --suite procedural_eval --envs 1 2 4
    python -m benchmarks.bench_evaluator --routes 0-7 --helpers 1 2

Per --envs value: "fresh" is one checkpoint scored the way the evaluator did before its pool (spawn the
env processes, load the town, drive, close); "pool" is the second checkpoint of a RoutePool whose
workers are already up, as the evaluator scores every checkpoint after its first. Per --helpers value:
a router, a lead evaluator and that many helper evaluators (one env process each, like the lead) run
as processes on loopback; the time is from the checkpoint's announcement to its stored result, pools
warm (a first checkpoint is scored before the timed one). Policies act by their mode.
On a 2-core machine more than two env processes cannot go faster; the figures show the overhead.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import common.sim  # noqa: F401  (registers the driving env)
from common.env_id import DEFAULT_ENV_ID
from common.evaluation import evaluate_suite, suite_entries
from common.ppo.vector_env import EnvFactory
from common.route_workers import RoutePool
from services.drivers import load_checkpoint_policy, parse_routes, read_checkpoint


def score_alone(policy, env: dict, routes: list[int], envs: int) -> tuple[float, float]:
    """(seconds with new processes, seconds with a warm pool) for one checkpoint."""
    started = time.perf_counter()
    evaluate_suite(policy, DEFAULT_ENV_ID, env, envs, seed=0, routes=routes)
    fresh = time.perf_counter() - started
    with RoutePool(DEFAULT_ENV_ID, {**env, "mode": "eval"}, min(envs, len(routes))) as pool:
        evaluate_suite(policy, DEFAULT_ENV_ID, env, envs, seed=0, routes=routes, pool=pool)
        started = time.perf_counter()
        evaluate_suite(policy, DEFAULT_ENV_ID, env, envs, seed=0, routes=routes, pool=pool)
        return fresh, time.perf_counter() - started


def score_shared(checkpoint: Path, env: dict, helpers: int, timeout: float = 1800.0) -> float:
    """Seconds from announcing a second checkpoint to its result, with a lead and ``helpers`` helpers."""
    from common.wire import keys
    from common.wire.codec import decode, encode
    from common.wire.schema import CheckpointAnnouncement, Heartbeat
    from common.wire.session import WireConfig, free_tcp_endpoint, open_session
    from services.results import query_results

    endpoint, run = free_tcp_endpoint(), "bench"
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        (folder / "checkpoints").mkdir()
        paths = [folder / "checkpoints" / f"checkpoint_00000000{k}.pt" for k in (1, 2)]
        for path in paths:
            shutil.copy(checkpoint, path)
        sets = [f'env_id="{DEFAULT_ENV_ID}"', f'results_dir="{folder / "evaluation"}"', "num_envs=1",
                *dotted("env", env)]
        wire = ["--run", run, "--mode", "client", "--connect", endpoint]
        base = [sys.executable, "-m", "services.cli"]
        argv = [argument for setting in sets for argument in ("--set", setting)]
        commands = {"router": [*base, "router", "--listen", endpoint], "lead": [*base, "evaluator", *wire, *argv]}
        for index in range(helpers):
            commands[f"helper-{index}"] = [*base, "evaluator", *wire, *argv, "--set", 'role="helper"',
                                           "--set", f'evaluator_id="helper-{index}"']
        logs = {name: (folder / f"{name}.log").open("w") for name in commands}
        processes = [subprocess.Popen(command, stdout=logs[name], stderr=subprocess.STDOUT)
                     for name, command in commands.items()]
        try:
            with open_session(WireConfig(run=run, mode="client", connect=(endpoint,), client_wait_s=30.0)) as session:
                idle: set[str] = set()

                def on_beat(sample) -> None:
                    beat = decode(sample.payload.to_bytes(), Heartbeat)
                    if beat.status.get("idle"):
                        idle.add(beat.instance)

                beats = session.declare_subscriber(keys.service_heartbeats(run, "evaluator"), on_beat)
                while len(idle) < 1 + helpers:  # announcements are not stored: every evaluator must be listening
                    if any(p.poll() is not None for p in processes):
                        raise SystemExit(f"an evaluator exited; see the logs in {folder}")
                    time.sleep(0.2)
                beats.undeclare()
                timed = 0.0
                for step, path in enumerate(paths, 1):
                    started = time.perf_counter()
                    session.put(keys.checkpoint(run, step), encode(CheckpointAnnouncement(step, step, str(path), time.time())))
                    while not any(r.step == step for r in query_results(session, run, timeout=2.0)):
                        if time.perf_counter() - started > timeout or any(p.poll() is not None for p in processes):
                            tails = "\n".join(f"--- {name}\n{(folder / f'{name}.log').read_text()[-1500:]}"
                                              for name in commands)
                            raise SystemExit(f"no result for checkpoint {step}; the services' logs:\n{tails}")
                        time.sleep(0.2)
                    timed = time.perf_counter() - started
                return timed
        finally:
            for process in processes[::-1]:
                process.terminate()
                process.wait()


def dotted(prefix: str, table: dict) -> list[str]:
    """--set overrides for a nested table: dotted keys, JSON literals (TOML's too for these values)."""
    found = []
    for key, value in table.items():
        if isinstance(value, dict):
            found += dotted(f"{prefix}.{key}", value)
        else:
            found.append(f"{prefix}.{key}={json.dumps(value)}")
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--policy", default="models/planrl-compact.pt")
    parser.add_argument("--suite", default="procedural_eval")
    parser.add_argument("--routes", help="route indices, e.g. 0-7 (default: all)")
    parser.add_argument("--envs", type=int, nargs="*", default=[1, 2, 4])
    parser.add_argument("--helpers", type=int, nargs="*", default=[])
    args = parser.parse_args()
    checkpoint = read_checkpoint(args.policy)
    env = {**checkpoint.env, "mode": "eval", "suite": args.suite}
    probe = EnvFactory(DEFAULT_ENV_ID, env)()
    policy = load_checkpoint_policy(checkpoint, probe.observation_space, probe.action_space)
    probe.close()
    routes = parse_routes(args.routes, len(suite_entries(env))) if args.routes else list(range(len(suite_entries(env))))
    print(f"{args.suite}: {len(routes)} routes, {Path(args.policy).name} by its mode")
    for envs in args.envs:
        fresh, pooled = score_alone(policy, env, routes, envs)
        print(f"  {envs} env process(es): new processes {fresh:6.1f} s   warm pool {pooled:6.1f} s")
    if args.helpers and args.routes:
        print("  (lead and helpers score the whole suite: --routes applies to the rows above only)")
    for helpers in args.helpers:
        print(f"  lead + {helpers} helper(s), 1 env process each: {score_shared(Path(args.policy), env, helpers):6.1f} s")


if __name__ == "__main__":
    main()
