"""Does traffic flow? The share of standing NPCs over suite routes driven by the scripted driver, and the outcomes.

    python benchmarks/bench_traffic_flow.py --suite nocrash_dense_Town02 --routes 0,15,17 --carla-dir ../shared/carla

Once a simulated second (after the first 10 s, while the inserted NPCs start off) the share of NPCs below
0.1 m/s is sampled; printed per route: its mean and max, the route's end event, completion, driving score,
walker and vehicle collisions; then the suite's DS, SR and totals. Cars waiting at red lights count as
standing, so a town of lights never goes near 0; a gridlock shows as a mean creeping towards 1. A whole
NoCrash-dense suite takes minutes on one core: pick routes.
"""

from __future__ import annotations

import argparse
import time

import libsumo
import numpy as np

from common.sim.env import EnvConfig, PlanRLEnv
from common.sim.scripted import ScriptedDriver

WARM_UP_STEPS = 100


def drive(env: PlanRLEnv, index: int) -> dict:
    env.reset(options={"route_index": index})
    driver = ScriptedDriver(geometry=env.ego_geometry)
    standing, steps = [], 0
    while True:
        _, _, terminated, truncated, info = env.step(driver.act(env.snapshot, env.route, "control"))
        steps += 1
        if steps % 10 == 0 and steps >= WARM_UP_STEPS:
            npcs = [vehicle for vehicle in libsumo.vehicle.getIDList() if vehicle != "ego"]
            if npcs:
                standing.append(float(np.mean([libsumo.vehicle.getSpeed(v) < 0.1 for v in npcs])))
        if terminated or truncated:
            break
    record = info["route_record"]
    return dict(route=index, event=info["event"] or "-", completion=record.route_completion,
                score=record.driving_score, success=record.success,
                walkers=record.collisions_pedestrian, vehicles=record.collisions_vehicle,
                standing_mean=float(np.mean(standing)) if standing else 0.0,
                standing_max=float(np.max(standing)) if standing else 0.0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="nocrash_dense_Town02")
    parser.add_argument("--routes", default="0,15", help="comma-separated route indices, or 'all'")
    parser.add_argument("--carla-dir", default="../shared/carla")
    args = parser.parse_args()
    env = PlanRLEnv(EnvConfig(mode="eval", suite=args.suite, action_mode="control", carla_dir=args.carla_dir))
    env.reset()
    count = len(env._suite.entries)
    indices = range(count) if args.routes == "all" else [int(k) for k in args.routes.split(",")]
    rows = []
    print(f"{'route':>5} {'end':>15} {'RC %':>6} {'DS':>6} {'walk':>4} {'veh':>4} {'stand mean':>10} {'max':>5} {'wall s':>6}")
    for index in indices:
        started = time.perf_counter()
        row = drive(env, index)
        rows.append(row)
        print(f"{index:>5} {row['event']:>15} {row['completion']:6.1f} {row['score']:6.1f} {row['walkers']:>4} "
              f"{row['vehicles']:>4} {row['standing_mean']:10.2f} {row['standing_max']:5.2f} "
              f"{time.perf_counter() - started:6.1f}", flush=True)
    env.close()
    print(f"{args.suite}: {len(rows)} routes, DS {np.mean([r['score'] for r in rows]):.1f}, "
          f"SR {np.mean([r['success'] for r in rows]):.2f}, walker collisions {sum(r['walkers'] for r in rows)}, "
          f"vehicle collisions {sum(r['vehicles'] for r in rows)}, "
          f"blocked {sum(r['event'] == 'blocked' for r in rows)}, "
          f"standing NPCs mean {np.mean([r['standing_mean'] for r in rows]):.2f} "
          f"max {max(r['standing_max'] for r in rows):.2f}")


if __name__ == "__main__":
    main()
