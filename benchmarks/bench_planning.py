"""Time per control step of the planner and of the PID tracker, beside the paper's figures.

Run from the checkout root: python -m benchmarks.bench_planning [--steps 5000]

Planning = Frenet projection of the ego + KF + both polynomials + sampling the 11 trajectory points
back to the world (paper Table II "Planning", 1.100 ms); control = one tracker call (paper "Control",
0.568 ms). The ego drives a closed loop round a 20 m radius S-curve, so the states timed are the ones a
rollout sees. One core, single thread; figures on a shared machine are noisy.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np

from common.control import TrajectoryTracker
from common.planning import PlannerConfig, ReferencePath, plan_trajectory
from common.sim.ego import EgoModel

PAPER_PLANNING_MS = 1.100
PAPER_CONTROL_MS = 0.568


def s_curve_route(radius: float = 20.0, repeats: int = 20) -> np.ndarray:
    """Alternating quarter circles left and right, about 1 m apart, like a route's lane-centre points."""
    points = [np.zeros((1, 2))]
    heading, position, side = 0.0, np.zeros(2), 1.0
    for _ in range(repeats):
        centre = position + radius * np.array([-math.sin(heading), math.cos(heading)]) * side
        start = heading - side * math.pi / 2
        angles = start + side * np.linspace(0.0, math.pi / 2, 32)[1:]
        arc = centre + radius * np.column_stack([np.cos(angles), np.sin(angles)])
        points.append(arc)
        position, heading, side = arc[-1], heading + side * math.pi / 2, -side
    return np.vstack(points)


def main(steps: int) -> None:
    reference = ReferencePath.from_points(s_curve_route())
    model = EgoModel()
    ego = model.reset(0.0, 0.0, 0.0, speed=6.0)
    config = PlannerConfig()
    tracker = TrajectoryTracker()
    rng = np.random.default_rng(0)
    planning, control = [], []
    s_hint = None
    for step in range(steps + 200):
        if step % 300 == 0:  # start over before the route ends
            ego = model.reset(0.0, 0.0, 0.0, speed=6.0)
            tracker.reset()
            s_hint = None
        accel_lon = float(np.clip(6.0 - ego.speed + rng.normal(0, 0.5), -3.2, 3.5))
        lateral_offset = float(rng.uniform(-0.5, 0.5))
        start = time.perf_counter()
        trajectory = plan_trajectory(reference, ego, accel_lon, lateral_offset, config, s_hint)
        middle = time.perf_counter()
        command = tracker.control(ego, trajectory)
        end = time.perf_counter()
        s_hint = float(trajectory.s[0])
        ego = model.step(command, 0.1)
        if step >= 200:  # warm-up
            planning.append(middle - start)
            control.append(end - middle)
    for name, samples, paper in (("planning", planning, PAPER_PLANNING_MS), ("control", control, PAPER_CONTROL_MS)):
        milliseconds = np.array(samples) * 1e3
        median = statistics.median(milliseconds)
        p99 = float(np.percentile(milliseconds, 99))
        print(f"{name:9s} median {median:.4f} ms  p99 {p99:.4f} ms  paper {paper:.3f} ms  "
              f"({paper / median:.0f}x faster than the paper)  n={len(milliseconds)}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="bench_planning", description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000, help="timed control steps (after 200 warm-up)")
    main(parser.parse_args().steps)
