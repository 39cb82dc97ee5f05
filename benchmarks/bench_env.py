"""Env steps per second for one process in dense traffic, per action mode, and where the time goes.

    python benchmarks/bench_env.py --steps 1000 --town grid_small --vehicles 80 --pedestrians 80

Each mode is driven by the scripted driver (so the ego moves through traffic as a policy would); episodes
that end are reset outside the timed region. Printed per mode: median and p99 of env.step, steps/s from
the mean, and the share of step time spent in the world (ego model + SUMO + rules), the BEV raster, the
planner, the PID controller, the reward, and everything else (bookkeeping, observation copies, info).
Target: 500 env steps/s per process (ISSUE 4); the paper's planning 1.100 ms and control 0.568 ms per
step were measured on an RTX 3090 box. Timings on a shared 2-core machine are noisy: rerun and compare.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from common.sim.env import EnvConfig, PlanRLEnv
from common.sim.scripted import ScriptedDriver

MODES = {
    "plan": dict(action_mode="plan"),
    "plan w/o KF": dict(action_mode="plan", feasibility_check=False),
    "control": dict(action_mode="control"),
    "plan + rule": dict(action_mode="plan", rule_brake=True),
}
PHASES = ("world", "raster", "planner", "controller", "reward")


def measure(name: str, fields: dict, args: argparse.Namespace) -> None:
    config = EnvConfig(towns=(args.town,), vehicles=(args.vehicles, args.vehicles + 1),
                       pedestrians=(args.pedestrians, args.pedestrians + 1), **fields)
    env = PlanRLEnv(config)
    driver = ScriptedDriver(geometry=env.world.config.ego.geometry)
    seed = args.seed
    env.reset(seed=seed)
    in_resets = dict.fromkeys(PHASES, 0.0)

    def step() -> float:
        nonlocal seed
        action = driver.act(env.snapshot, env.route, config.action_mode)
        started = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        elapsed = time.perf_counter() - started
        if terminated or truncated:
            seed += 1
            before_reset = dict(env.timings)
            env.reset(seed=seed)
            for phase in PHASES:  # resets are not timed; keep their phases out of the shares too
                in_resets[phase] += env.timings[phase] - before_reset[phase]
        return elapsed

    for _ in range(args.warmup):
        step()
    before = {phase: env.timings[phase] - in_resets[phase] for phase in PHASES}
    durations = np.array([step() for _ in range(args.steps)])
    spent = {phase: env.timings[phase] - in_resets[phase] - before[phase] for phase in PHASES}
    resets = seed - args.seed
    env.close()
    total = durations.sum()
    shares = "  ".join(f"{phase} {100 * spent[phase] / total:4.1f}%" for phase in PHASES)
    other = 100 * (total - sum(spent.values())) / total
    print(f"{name:12s} median {1e3 * np.median(durations):.3f} ms  p99 {1e3 * np.percentile(durations, 99):.3f} ms  "
          f"{args.steps / total:6.0f} steps/s  | {shares}  other {other:4.1f}%  (resets {resets})")
    print(f"{'':12s} per step: world {1e3 * spent['world'] / args.steps:.3f} ms, raster "
          f"{1e3 * spent['raster'] / args.steps:.3f} ms, planner {1e3 * spent['planner'] / args.steps:.3f} ms "
          f"(paper 1.100), controller {1e3 * spent['controller'] / args.steps:.3f} ms (paper 0.568)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=1000, help="timed steps per mode")
    parser.add_argument("--warmup", type=int, default=100, help="untimed steps first")
    parser.add_argument("--town", default="grid_small")
    parser.add_argument("--vehicles", type=int, default=80)
    parser.add_argument("--pedestrians", type=int, default=80)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--modes", nargs="*", default=list(MODES), choices=list(MODES))
    args = parser.parse_args()
    print(f"town {args.town}, {args.vehicles} vehicles, {args.pedestrians} pedestrians; target >= 500 steps/s")
    for name in args.modes:
        measure(name, MODES[name], args)


if __name__ == "__main__":
    main()
