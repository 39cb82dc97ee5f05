"""CARLA route files on the imported CARLA maps: Leaderboard v1 route XML and the NoCrash route files.

Both list waypoints in CARLA world coordinates (x, y, yaw in degrees, left-handed). They become net
coordinates by ``towns.carla_to_net`` (flip y, add the netOffset) and headings by yaw_net = −yaw_carla;
the route is then A* through the waypoints in order (``routes.plan_route``), each waypoint snapped to
the lane under it as CARLA's ``Map.get_waypoint`` does (the nearest, junction lanes included; the yaw
only chooses between lanes that both hold the point: the files' yaws are wrong in places).
"""

from __future__ import annotations

import dataclasses
import math
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from common.sim.routes import LaneGraph, RoutesConfig, plan_route
from common.sim.state import Route
from common.sim.sumo.towns import carla_to_net


CARLA_XODR = {"Town01": "Town01.xodr", "Town02": "Town02.xodr", "Town03": "Town03_pre0910.xodr",
              "Town04": "Town04.xodr", "Town05": "Town05_pre0910.xodr", "Town06": "Town06.xodr"}
"""The OpenDRIVE file of each CARLA town under ``<carla dir>/maps/xodr`` (Town03 and Town05 as of
CARLA 0.9.10, the version Roach trained on)."""
CARLA_DIR_VARIABLE = "PLANRL_CARLA_DIR"


def default_carla_dir(given: str | Path | None = None) -> Path:
    """``given``, else $PLANRL_CARLA_DIR, else ../shared/carla beside the checkout (it may not exist)."""
    if given:
        return Path(given)
    if os.environ.get(CARLA_DIR_VARIABLE):
        return Path(os.environ[CARLA_DIR_VARIABLE])
    return Path(__file__).resolve().parents[3] / "shared" / "carla"


def carla_maps(carla_dir: Path) -> dict[str, Path]:
    """The CARLA towns whose map is in ``carla_dir``: name → .xodr path."""
    found = {town: Path(carla_dir) / "maps" / "xodr" / name for town, name in CARLA_XODR.items()}
    return {town: path for town, path in found.items() if path.is_file()}


@dataclasses.dataclass(frozen=True)
class CarlaRoute:
    """One route of a CARLA route file, still in CARLA coordinates."""

    route_id: str
    town: str
    """CARLA town name, e.g. Town01."""
    waypoints: np.ndarray
    """(N, 2) CARLA (x, y) [m]."""
    yaw: np.ndarray
    """(N,) CARLA yaw [deg]."""

    def to_net(self, offset: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
        """Waypoints and headings [rad] in the frame of a net imported from the town's .xodr."""
        return carla_to_net(self.waypoints, offset), -np.radians(self.yaw)

    def plan(self, graph: LaneGraph, offset: tuple[float, float], config: RoutesConfig = RoutesConfig()) -> Route:
        points, headings = self.to_net(offset)
        route, _ = plan_route(graph, points, config, headings)
        return route


def read_route_file(path: Path, town: str | None = None) -> list[CarlaRoute]:
    """Routes of a Leaderboard (``<route id town><waypoint .../>``) or NoCrash (``<ego_vehicle>``) file.

    NoCrash files carry no town attribute: pass ``town`` (their folder is named after it).
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as error:
        raise ValueError(f"cannot read CARLA route file {path}: {error}") from error
    routes = []
    for element in root.iter("route"):
        route_town = element.get("town") or town or path.parent.name
        points = [(float(w.get("x")), float(w.get("y")), float(w.get("yaw", "0"))) for w in element.iter("waypoint")]
        if len(points) < 2:
            raise ValueError(f"{path}: route {element.get('id')} has {len(points)} waypoint(s), needs at least 2")
        array = np.asarray(points)
        routes.append(CarlaRoute(str(element.get("id")), route_town, array[:, :2], array[:, 2]))
    if not routes:
        raise ValueError(f"{path} holds no <route> elements")
    return routes


def heading_matches(route: Route, headings: np.ndarray, tolerance: float = math.pi / 2) -> bool:
    """The route starts in the direction of the first waypoint's heading (a sanity check of the frames)."""
    start = route.points[min(3, len(route.points) - 1)] - route.points[0]
    direction = math.atan2(start[1], start[0])
    return abs(math.atan2(math.sin(direction - headings[0]), math.cos(direction - headings[0]))) < tolerance
