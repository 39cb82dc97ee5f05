"""Plan every route of the CARLA suites (and the procedural ones) and print failures and timings.

    python -m benchmarks.check_routes [--carla ../shared/carla] [suite ...]

Planning alone, as ``common.sim.sumo.world`` does it (lane graph of the town, ``plan_route`` through the
waypoints); no SUMO run. For each planned route it also prints how far the route's start and end lie
from the first and last waypoint, which shows a dropped or misplaced piece.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter
from pathlib import Path

import numpy as np

from common.sim import suites
from common.sim.sumo.road_map import read_net
from common.sim.routes import LaneGraph, RouteError, RoutesConfig, plan_route
from common.sim.sumo.towns import load_town

CARLA_SUITES = ["leaderboard_training", "leaderboard_testing"] + [
    f"nocrash_{level}_{town}" for town in ("Town01", "Town02") for level in ("empty", "regular", "dense")
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--carla", type=Path, default=Path("/work/shared/carla"))
    parser.add_argument("--end-tolerance", type=float, default=3.0, help="flag routes whose ends miss the waypoints by more [m]")
    parser.add_argument("--max-detour", type=float, default=2.0, help="flag routes longer than this times the waypoint polyline")
    parser.add_argument("suites", nargs="*")
    args = parser.parse_args()
    names = args.suites or (suites.suite_names() if not args.carla.is_dir() else
                            [n for n in suites.suite_names() if not n.startswith(("nocrash", "leaderboard"))] + CARLA_SUITES)
    graphs: dict[str, LaneGraph] = {}
    totals = Counter()
    for name in names:
        suite = suites.load_suite(name, args.carla)
        planned, failures, seconds = 0, [], []
        worst = {"missed": (0.0, ""), "detour": (0.0, ""), "turn": (0.0, "")}
        for entry in suite.entries:
            if entry.town not in graphs:
                start = time.perf_counter()
                graphs[entry.town] = LaneGraph(read_net(load_town(entry.town).net_path))
                print(f"  lane graph of {Path(entry.town).name}: {time.perf_counter() - start:.2f} s")
            graph = graphs[entry.town]
            start = time.perf_counter()
            try:
                route, _ = plan_route(graph, entry.waypoints, RoutesConfig())
            except RouteError as error:
                failures.append(f"{entry.route_id}: {error}")
                continue
            finally:
                seconds.append(time.perf_counter() - start)
            first = float(np.linalg.norm(route.points[0] - entry.waypoints[0, :2]))
            last = float(np.linalg.norm(route.points[-1] - entry.waypoints[-1, :2]))
            missed = max(_distance_to(route.points, w) for w in entry.waypoints[:, :2])
            detour = route.length / float(np.sum(np.linalg.norm(np.diff(entry.waypoints[:, :2], axis=0), axis=1)))
            turn = _sharpest_turn(route.points, 15.0)
            worst["missed"] = max(worst["missed"], (missed, entry.route_id))
            worst["detour"] = max(worst["detour"], (detour, entry.route_id))
            worst["turn"] = max(worst["turn"], (turn, entry.route_id))
            if max(first, last) > args.end_tolerance:
                failures.append(f"{entry.route_id}: planned, but start {first:.1f} m / end {last:.1f} m from the waypoints")
                continue
            planned += 1
            dense = len(entry.waypoints) >= 5  # a start and a goal alone say nothing about detours
            if missed > args.end_tolerance or dense and detour > args.max_detour or turn > 150.0:
                failures.append(f"{entry.route_id}: (note) passes {missed:.1f} m from a waypoint, "
                                f"{detour:.2f}x the waypoints' length, turns {turn:.0f} deg within 15 m")
        totals["planned"] += planned
        totals["routes"] += len(suite.entries)
        print(f"{name}: {planned}/{len(suite.entries)} plan (ends within {args.end_tolerance} m); median {1000 * np.median(seconds):.0f} ms, "
              f"max {1000 * max(seconds):.0f} ms")
        print("    worst: " + ", ".join(f"{key} {value:.2f} ({route_id})" for key, (value, route_id) in worst.items()))
        for failure in failures:
            print(f"    {failure}")
    print(f"all: {totals['planned']}/{totals['routes']}")


def _distance_to(points: np.ndarray, point: np.ndarray) -> float:
    start, end = points[:-1], points[1:]
    segment = end - start
    t = np.clip(np.einsum("ij,ij->i", point - start, segment) / np.maximum(np.einsum("ij,ij->i", segment, segment), 1e-12), 0, 1)
    return float(np.min(np.linalg.norm(start + t[:, None] * segment - point, axis=1)))


def _sharpest_turn(points: np.ndarray, within: float) -> float:
    """Largest heading change between route points ``within`` metres apart (1 m spacing) [deg]."""
    step = np.diff(points, axis=0)
    heading = np.unwrap(np.arctan2(step[:, 1], step[:, 0]))
    k = min(int(round(within)), len(heading) - 1)
    return float(np.degrees(np.abs(heading[k:] - heading[:-k]).max())) if k > 0 else 0.0


if __name__ == "__main__":
    main()
