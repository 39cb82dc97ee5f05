"""What the world needs to know about a town that no episode changes, read from its SUMO net once.

The world (``common.sim.sumo.world``) builds a ``TownIndex`` the first time it loads a town and keeps it for
every later reset there: the road map the BEV and the referee use, the lane graph
routes are planned on, the stop lines of lights and stop signs, the sidewalks and crossings walkers
use, and ``road_surface``, the raster that tells a walker standing on a car lane.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from common.sim.drivable import DrivableArea
from common.sim.sumo.road_map import build_road_map, is_car_lane, lane_polygon
from common.sim.routes import LaneGraph
from common.sim.rules import StopLine
from common.sim.state import RoadMap
from common.sim.sumo.towns import Town

TURN_SWEPT_WIDTH = 3.0
"""Width of the band a car sweeps along a junction lane, its width with a margin for corner cutting [m]."""
ROAD_DEPTH = 0.2
"""How far inside the car surface a walker's centre must be to count as on the road [m]. Walking areas of
imported towns overlap turning lanes, and walkers waiting there stand where a turning car drives."""


@dataclasses.dataclass(frozen=True)
class LightLane:
    """An incoming lane controlled by a traffic light."""

    tls: str
    stop: StopLine
    link_by_next: dict[str, int]
    """First lane after the stop line (internal or not) → the TLS link index that governs it."""
    default_link: int
    """The straight-on link, shown when the ego's route does not use this lane."""


@dataclasses.dataclass
class TownIndex:
    """Everything about a town that does not change between episodes."""

    town: Town
    road_map: RoadMap
    graph: LaneGraph
    lights: list[LightLane]
    light_middles: np.ndarray
    """(M, 2) midpoints of the ``lights`` stop lines, for one vectorised distance test per step."""
    stops: list[StopLine]
    stop_middles: np.ndarray
    sidewalks: dict[str, tuple[np.ndarray, float]]
    crossings: dict[str, tuple[np.ndarray, float]]
    """Crossing edge id → (centre line, width)."""
    road_surface: DrivableArea
    lane_index: dict[str, int]

    @staticmethod
    def build(town: Town, net) -> TownIndex:
        """The index of ``town`` from its net (``road_map.read_net``)."""
        road_map = build_road_map(net, town.name)
        lights = traffic_lights(net)
        stops = stop_lines(net)
        return TownIndex(
            town=town,
            road_map=road_map,
            graph=LaneGraph(net),
            lights=lights,
            light_middles=np.array([light.stop.middle for light in lights]).reshape(-1, 2),
            stops=stops,
            stop_middles=np.array([stop.middle for stop in stops]).reshape(-1, 2),
            sidewalks={
                lane.getID(): (np.asarray(lane.getShape()), lane.getLength())
                for edge in net.getEdges() if edge.getFunction() == ""
                for lane in edge.getLanes() if lane.allows("pedestrian") and not lane.allows("passenger")
            },
            crossings={
                edge.getID(): (np.asarray(edge.getLanes()[0].getShape()), edge.getLanes()[0].getWidth())
                for edge in net.getEdges() if edge.getFunction() == "crossing"
            },
            road_surface=road_surface(road_map, net),
            lane_index={lane.getID(): lane.getIndex() for edge in net.getEdges() for lane in edge.getLanes()},
        )


def road_surface(road_map: RoadMap, net) -> DrivableArea:
    """Where cars drive, shrunk by ``ROAD_DEPTH``: a walker whose centre is here stands on the road.

    Car lanes at their width; junction lanes only as wide as a car sweeps (``TURN_SWEPT_WIDTH``): SUMO
    draws a turning lane at full lane width across the corner's walking area, where walkers wait for
    their green beside, not in, the path of turning cars."""
    polygons = []
    for edge in net.getEdges():
        for lane in edge.getLanes():
            if is_car_lane(lane):
                width = lane.getWidth() if edge.getFunction() == "" else min(lane.getWidth(), TURN_SWEPT_WIDTH)
                polygons.append(lane_polygon(np.asarray(lane.getShape()), width))
    area = DrivableArea.from_road_map(dataclasses.replace(road_map, drivable=tuple(polygons)), tolerance=0.0)
    depth = int(round(ROAD_DEPTH / area.resolution))
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * depth + 1, 2 * depth + 1))
    return dataclasses.replace(area, mask=cv2.erode(area.mask, disc))


def traffic_lights(net) -> list[LightLane]:
    """The car lanes ending at a light, each with the link indices of the lanes it leads to."""
    lanes: dict[str, tuple[str, StopLine, dict[str, int], list[int]]] = {}
    for edge in net.getEdges():
        if edge.getFunction() != "":
            continue
        for lane in edge.getLanes():
            if not is_car_lane(lane):
                continue
            for connection in lane.getOutgoing():
                tls, index = connection.getTLSID(), connection.getTLLinkIndex()
                if not tls or index < 0 or not is_car_lane(connection.getToLane()):
                    continue
                if lane.getID() not in lanes:
                    stop = StopLine.at_lane_end(lane.getID(), np.asarray(lane.getShape()), lane.getWidth())
                    lanes[lane.getID()] = (tls, stop, {}, [index])
                _, _, by_next, default = lanes[lane.getID()]
                by_next[connection.getViaLaneID() or connection.getToLane().getID()] = index
                by_next[connection.getToLane().getID()] = index
                if connection.getDirection() == "s":
                    default[0] = index
    return [LightLane(tls, stop, by_next, default[0]) for tls, stop, by_next, default in lanes.values()]


def stop_lines(net) -> list[StopLine]:
    """The ends of car lanes whose connections are a stop sign ("s") or an all-way stop ("w")."""
    stops = []
    for edge in net.getEdges():
        if edge.getFunction() != "":
            continue
        for lane in edge.getLanes():
            if is_car_lane(lane) and any(c.getState() in ("s", "w") for c in lane.getOutgoing()):
                stops.append(StopLine.at_lane_end(lane.getID(), np.asarray(lane.getShape()), lane.getWidth()))
    return stops
