"""Named, fixed evaluation suites: each entry gives the town, the route (waypoints), traffic counts and seed.

Procedural suites are TOML files beside this module (``suites/<name>.toml``, one ``[[route]]`` table per
entry, waypoints in the town's net coordinates). CARLA suites are built from the route files in a CARLA
data folder (``../shared/carla``) when it is there: NoCrash (Town01/Town02 × empty/regular/dense) and
the Leaderboard v1 training and testing routes, with Roach's per-town traffic (roach_facts.md §5).
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np

from common.sim.carla import CARLA_XODR as _XODR, read_route_file
from common.sim.sumo.towns import import_opendrive, net_offset
from common.sim.sumo.traffic import NOCRASH_TRAFFIC

SUITE_DIR = Path(__file__).with_name("suites")

LEADERBOARD_TRAFFIC = {
    "Town01": (120, 120), "Town02": (70, 70), "Town03": (70, 70),
    "Town04": (150, 80), "Town05": (120, 120), "Town06": (120, 80),
}
"""(vehicles, pedestrians) Roach's leaderboard env spawns per CARLA town."""



@dataclasses.dataclass(frozen=True)
class SuiteEntry:
    route_id: str
    town: str
    """A shipped town name or the path of a .xodr/.net.xml."""
    waypoints: np.ndarray
    """(N, 2) x, y or (N, 3) x, y, heading [m, rad] in the town's net coordinates; A* goes through them."""
    vehicles: int
    pedestrians: int
    seed: int

    def repetition(self, number: int) -> SuiteEntry:
        """The entry as driven in repetition ``number`` (0: as written): the same route with another
        traffic seed (the leaderboard's repetitions)."""
        if number < 0:
            raise ValueError(f"repetition must not be negative, got {number}")
        return self if number == 0 else dataclasses.replace(self, seed=repetition_seed(self.seed, number))


def repetition_seed(seed: int, number: int) -> int:
    """Traffic seed of repetition ``number`` of a route written with ``seed``: far from the other routes'
    seeds (suites number them 0, 1, 2, ...), within SUMO's 31-bit range."""
    return (seed + _REPETITION_SEED_STEP * number) % (2**31 - 1)


_REPETITION_SEED_STEP = 1_000_003


@dataclasses.dataclass(frozen=True)
class Suite:
    name: str
    entries: tuple[SuiteEntry, ...]


def suite_names(carla_dir: Path | None = None) -> list[str]:
    names = sorted(path.stem for path in SUITE_DIR.glob("*.toml"))
    if carla_dir is not None and Path(carla_dir).is_dir():
        names += [f"nocrash_{level}_{town}" for town in ("Town01", "Town02") for level in NOCRASH_TRAFFIC]
        names += ["leaderboard_training", "leaderboard_testing"]
    return names


def load_suite(name: str, carla_dir: Path | None = None, cache_dir: Path | None = None) -> Suite:
    """A suite by name, or a suite file's path (``*.toml``, as the shipped ones); CARLA suites need
    ``carla_dir`` (they import the maps, cached)."""
    path = Path(name) if name.endswith(".toml") else SUITE_DIR / f"{name}.toml"
    if name.endswith(".toml") and not path.is_file():
        raise ValueError(f"suite file {name} not found")
    if path.is_file():
        return _read_toml(path.stem, path)
    if name.startswith(("nocrash_", "leaderboard_")):
        if carla_dir is None or not Path(carla_dir).is_dir():
            raise ValueError(f"suite {name} needs the CARLA data folder (maps and routes); none given or found")
        return _carla_suite(name, Path(carla_dir), cache_dir)
    levels = "|".join(NOCRASH_TRAFFIC)
    raise ValueError(f"unknown suite {name!r}; known: {', '.join(suite_names())}, nocrash_<{levels}>_<Town01|Town02>, "
                     "leaderboard_training, leaderboard_testing (these need the CARLA data folder), or a suite "
                     "file (.toml)")


def _read_toml(name: str, path: Path) -> Suite:
    data = tomllib.loads(path.read_text())
    entries = []
    for k, item in enumerate(data.get("route", [])):
        missing = {"id", "town", "waypoints", "vehicles", "pedestrians", "seed"} - set(item)
        if missing:
            raise ValueError(f"{path}: route {k} lacks {', '.join(sorted(missing))}")
        waypoints = np.asarray(item["waypoints"], dtype=float)
        if waypoints.ndim != 2 or waypoints.shape[1] != 2 or len(waypoints) < 2:
            raise ValueError(f"{path}: route {item['id']} needs at least two [x, y] waypoints")
        entries.append(SuiteEntry(str(item["id"]), item["town"], waypoints, int(item["vehicles"]),
                                  int(item["pedestrians"]), int(item["seed"])))
    if not entries:
        raise ValueError(f"{path} holds no [[route]] entries")
    return Suite(name, tuple(entries))


def _carla_suite(name: str, carla_dir: Path, cache_dir: Path | None) -> Suite:
    if name.startswith("nocrash_"):
        _, level, town = name.split("_", 2)
        if level not in NOCRASH_TRAFFIC or town not in ("Town01", "Town02"):
            raise ValueError(f"unknown NoCrash suite {name}; levels {', '.join(NOCRASH_TRAFFIC)}, towns Town01/Town02")
        routes = read_route_file(carla_dir / "routes" / "nocrash" / town / "routes.xml", town)
        traffic = {town: NOCRASH_TRAFFIC[level][town]}
    else:
        split = name.removeprefix("leaderboard_")
        if split not in ("training", "testing", "devtest"):
            raise ValueError(f"unknown leaderboard suite {name}; use leaderboard_training or leaderboard_testing")
        routes = read_route_file(carla_dir / "routes" / "leaderboard_v1" / f"routes_{split}.xml")
        traffic = LEADERBOARD_TRAFFIC
    entries = []
    offsets: dict[str, tuple[Path, tuple[float, float]]] = {}
    for k, route in enumerate(routes):
        if route.town not in offsets:
            town = import_opendrive(carla_dir / "maps" / "xodr" / _XODR[route.town], cache_dir)
            offsets[route.town] = (carla_dir / "maps" / "xodr" / _XODR[route.town], net_offset(town.net_path))
        xodr, offset = offsets[route.town]
        vehicles, pedestrians = traffic[route.town]
        points, headings = route.to_net(offset)
        entries.append(SuiteEntry(f"{route.town}_{route.route_id}", str(xodr), np.column_stack([points, headings]),
                                  vehicles, pedestrians, seed=k))
    return Suite(name, tuple(entries))
