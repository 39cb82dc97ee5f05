"""World steps per second for one process in a dense town, the ego following its route.

    python benchmarks/bench_world.py --town grid_two_lane --vehicles 80 --pedestrians 120 --steps 2000

Times World.step (ego model, moveToXY, SUMO step with the sublane model, context subscriptions, signals,
rules) after a warm-up, and prints the median and p99 per step. sumo.md measured 0.35-0.55 ms for SUMO
alone with a 50 m subscription (about 55 vehicles); the paper gives no simulator figure to compare with.
On a shared 2-core box expect ±30 % noise.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from common.sim.referee import refereed
from common.sim.sumo.world import World, WorldConfig
from common.vehicle import VehicleControl, VehicleGeometry


def pursue(snapshot, route, speed: float, geometry: VehicleGeometry) -> VehicleControl:
    ego = snapshot.ego
    arc = route.arc_length
    ahead = snapshot.progress.distance_along + max(5.0, 0.8 * ego.speed)
    target = np.array([np.interp(ahead, arc, route.points[:, 0]), np.interp(ahead, arc, route.points[:, 1])])
    alpha = math.atan2(target[1] - ego.y, target[0] - ego.x) - ego.yaw
    steer = math.atan2(2 * geometry.wheelbase * math.sin(alpha), max(float(np.hypot(*(target - [ego.x, ego.y]))), 1e-3))
    error = speed - ego.speed
    return VehicleControl(min(max(0.4 * error, 0.0), 1.0), max(min(steer / geometry.max_steer_angle, 1.0), -1.0),
                          min(max(-0.5 * error, 0.0), 1.0))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--town", default="grid_two_lane")
    parser.add_argument("--vehicles", type=int, default=80)
    parser.add_argument("--pedestrians", type=int, default=120)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--warmup", type=int, default=200)
    parser.add_argument("--lane-model", action="store_true", help="SUMO lane model instead of sublanes")
    args = parser.parse_args(argv)
    config = WorldConfig(lateral_resolution=None if args.lane_model else 0.8)
    geometry = config.ego.geometry
    with refereed(World(config)) as world:
        start = time.perf_counter()
        snapshot = world.reset(args.town, seed=0, vehicles=args.vehicles, pedestrians=args.pedestrians)
        reset_ms = (time.perf_counter() - start) * 1e3
        times, near = [], []
        for k in range(args.warmup + args.steps):
            control = pursue(snapshot, world.route, 6.0, geometry)
            begin = time.perf_counter()
            snapshot = world.step(control)
            if k >= args.warmup:
                times.append(time.perf_counter() - begin)
                near.append(len(snapshot.vehicles) + len(snapshot.pedestrians))
            if snapshot.events.terminal_event():
                snapshot = world.reset(args.town, seed=k, vehicles=args.vehicles, pedestrians=args.pedestrians)
    ms = np.asarray(times) * 1e3
    print(f"town {args.town}, {args.vehicles} vehicles, {args.pedestrians} pedestrians, "
          f"{'lane' if args.lane_model else 'sublane'} model; reset {reset_ms:.0f} ms (town build/cache included)")
    print(f"agents within 50 m: median {np.median(near):.0f}")
    print(f"World.step: median {np.median(ms):.3f} ms, p99 {np.percentile(ms, 99):.3f} ms, "
          f"{1e3 / ms.mean():.0f} steps/s (mean)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
