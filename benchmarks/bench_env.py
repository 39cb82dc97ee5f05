"""Env steps per second for one process in dense traffic, per action mode and preset, and where the time goes.

    python benchmarks/bench_env.py --steps 1000 --town grid_small --vehicles 80 --pedestrians 80
    python benchmarks/bench_env.py --modes plan --presets paper compact     # 192 px vs 96 px BEV

Each preset's env (its BEV size: paper 192 px, compact 96 px; common/presets.py) is built for every mode,
each in a process of its own (libsumo runs one simulation per process); they take turns in chunks of 50
steps, never at once, so a busy neighbour slows them alike, and the speed-up over the first is printed.
Each mode is driven by the scripted driver (so the ego moves through traffic as a policy would); episodes
that end are reset outside the timed region. Printed per mode: median and p99 of env.step, steps/s from
the mean, and the share of step time spent in the world (ego model + SUMO + rules), the BEV raster, the
planner, the PID controller, the reward, and everything else (bookkeeping, observation copies, info).
``--egos 1 4 8 16`` measures instead per-ego steps/s with K egos sharing one town, resets included
(``benchmarks/ego_rates.py``):

    python -m benchmarks.bench_env --egos 1 4 8 16 --presets compact --town grid_two_lane --steps 2000 \
        --warmup 150 --baseline-tree /tmp/planrl-main    # after: git archive main | tar -x -C /tmp/planrl-main

Target: 500 env steps/s per process (ISSUE 4); the paper's planning 1.100 ms and control 0.568 ms per
step were measured on an RTX 3090 box. Timings on a shared 2-core machine are noisy: rerun and compare.
"""

from __future__ import annotations

import argparse
import multiprocessing
import time

import numpy as np

from common.config import from_dict
from common.presets import PRESETS
from common.sim.env import EnvConfig, PlanRLEnv
from common.sim.scripted import ScriptedDriver

MODES = {
    "plan": dict(action_mode="plan"),
    "plan w/o KF": dict(action_mode="plan", feasibility_check=False),
    "control": dict(action_mode="control"),
    "plan + rule": dict(action_mode="plan", rule_brake=True),
}
PHASES = ("world", "raster", "planner", "controller", "reward")
CHUNK = 50


class Timed:
    """One env driven by the scripted driver; step times and phase times outside resets."""

    def __init__(self, fields: dict, preset: str, args: argparse.Namespace) -> None:
        settings = {"towns": [args.town], "vehicles": [args.vehicles, args.vehicles + 1],
                    "pedestrians": [args.pedestrians, args.pedestrians + 1], **fields,
                    **PRESETS[preset].env_settings("PlanRL/Town-v0")}
        self.config = from_dict(EnvConfig, settings)
        self.env = PlanRLEnv(self.config)
        self.driver = ScriptedDriver(geometry=self.env.ego_geometry)
        self.seed = self.first_seed = args.seed
        self.env.reset(seed=self.seed)
        self.in_resets = dict.fromkeys(PHASES, 0.0)
        self.durations: list[float] = []
        self.before: dict[str, float] = {}

    def step(self, timed: bool) -> None:
        env = self.env
        action = self.driver.act(env.snapshot, env.route, self.config.action_mode)
        started = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        if timed:
            self.durations.append(time.perf_counter() - started)
        if terminated or truncated:
            self.seed += 1
            before_reset = dict(env.timings)
            env.reset(seed=self.seed)
            for phase in PHASES:  # resets are not timed; keep their phases out of the shares too
                self.in_resets[phase] += env.timings[phase] - before_reset[phase]

    def start_timing(self) -> None:
        self.before = {phase: self.env.timings[phase] - self.in_resets[phase] for phase in PHASES}

    def report(self, name: str, baseline: float | None) -> float:
        durations = np.array(self.durations)
        spent = {phase: self.env.timings[phase] - self.in_resets[phase] - self.before[phase] for phase in PHASES}
        self.env.close()
        total, steps = durations.sum(), len(durations)
        shares = "  ".join(f"{phase} {100 * spent[phase] / total:4.1f}%" for phase in PHASES)
        other = 100 * (total - sum(spent.values())) / total
        rate = steps / total
        versus = f"  x{rate / baseline:.2f}" if baseline else ""
        print(f"{name:22s} median {1e3 * np.median(durations):.3f} ms  p99 {1e3 * np.percentile(durations, 99):.3f} ms  "
              f"{rate:6.0f} steps/s{versus}  | {shares}  other {other:4.1f}%  (resets {self.seed - self.first_seed})")
        print(f"{'':22s} per step: world {1e3 * spent['world'] / steps:.3f} ms, raster "
              f"{1e3 * spent['raster'] / steps:.3f} ms, planner {1e3 * spent['planner'] / steps:.3f} ms "
              f"(paper 1.100), controller {1e3 * spent['controller'] / steps:.3f} ms (paper 0.568)")
        return rate


def serve(connection, name: str, fields: dict, preset: str, args: argparse.Namespace) -> None:
    """Child process: one Timed env, stepping on request: ("warm"|"time", n), ("start",), ("report", baseline)."""
    env = Timed(fields, preset, args)
    while True:
        command, *values = connection.recv()
        if command == "start":
            env.start_timing()
            connection.send(None)
        elif command == "report":
            connection.send(env.report(f"{name} [{preset}]", values[0]))
            return
        else:
            for _ in range(values[0]):
                env.step(timed=command == "time")
            connection.send(None)


def measure(name: str, fields: dict, args: argparse.Namespace) -> None:
    context = multiprocessing.get_context("spawn")
    children = []
    for preset in args.presets:
        parent_end, child_end = context.Pipe()
        process = context.Process(target=serve, args=(child_end, name, fields, preset, args))
        process.start()
        children.append((parent_end, process))

    def each(*message) -> list:
        results = []
        for connection, _ in children:  # one at a time: the envs never compete for the cores
            connection.send(message)
            results.append(connection.recv())
        return results

    each("warm", args.warmup)
    each("start")
    for done in range(0, args.steps, CHUNK):
        each("time", min(CHUNK, args.steps - done))
    baseline = None
    for connection, process in children:
        connection.send(("report", baseline))
        rate = connection.recv()
        baseline = baseline or rate
        process.join()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=1000, help="timed steps per mode (--egos: ego steps per row)")
    parser.add_argument("--warmup", type=int, default=100, help="untimed steps first (--egos: town steps)")
    parser.add_argument("--town", default="grid_small")
    parser.add_argument("--vehicles", type=int, default=80)
    parser.add_argument("--pedestrians", type=int, default=80)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--modes", nargs="*", default=list(MODES), choices=list(MODES))
    parser.add_argument("--presets", nargs="+", default=["paper", "compact"], choices=list(PRESETS),
                        help="presets whose BEV settings are compared (default: paper compact)")
    parser.add_argument("--egos", type=int, nargs="*", default=None,
                        help="per-ego steps/s of K egos in one town (and one ego per town) instead, for each K given")
    parser.add_argument("--chunk", type=int, default=300, help="--egos: ego steps per turn of each row")
    parser.add_argument("--baseline-tree", default="", help="--egos: run the one-ego-per-town row from this checkout")
    args = parser.parse_args()
    if args.egos is not None:
        from benchmarks.ego_rates import measure as measure_egos

        measure_egos(argparse.Namespace(**{**vars(args), "preset": args.presets[0], "episodes_per_town": 0}))
        return
    print(f"town {args.town}, {args.vehicles} vehicles, {args.pedestrians} pedestrians; target >= 500 steps/s")
    for name in args.modes:
        measure(name, MODES[name], args)


if __name__ == "__main__":
    main()
