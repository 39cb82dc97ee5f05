"""The ego as SUMO sees it: a vehicle SUMO does not drive, placed each step where our ego model put it.

SUMO positions a vehicle by its front bumper, so the ego is moved there with ``moveToXY(keepRoute=2)``
(anywhere, lane or not) and given its speed, with SUMO's own speed and lane-change control off. SUMO
must also know the ego's route edges: only then does it register the ego as approaching its next
junction, so NPCs with lower priority yield to it there instead of turning into it (with a one-edge
route the ego was a foe only once inside).
"""

from __future__ import annotations

import math

import libsumo

from common.sim.routes import LaneGraph
from common.sim.state import Route
from common.vehicle import EgoState, VehicleGeometry

MATCH_RADIUS = 10.0
"""Lanes farther than this from the ego's front are not searched for the one it is on [m]. SUMO's default
of 100 m made ``moveToXY`` cost 1.6 ms per ego step on CARLA's towns (0.4 ms at 10 m, Town01-06 with 8
egos); an ego farther than this from every lane is still placed where it is, on its last lane."""

EGO = "ego"
"""The (first) ego's vehicle id in SUMO."""
_TYPE = "ego_type"


def ego_id(index: int) -> str:
    """SUMO vehicle id of ego ``index`` of a town: ``EGO`` for the first, so one ego is as it always was."""
    return EGO if index == 0 else f"{EGO}{index}"


class SumoEgo:
    """Vehicle ``vehicle`` (an ego) of the running simulation, in a town whose lane graph is ``graph``."""

    def __init__(self, graph: LaneGraph, geometry: VehicleGeometry, vehicle: str = EGO) -> None:
        self.graph = graph
        self.geometry = geometry
        self.vehicle = vehicle

    def add(self, route: Route, lane_index: dict[str, int], ego: EgoState, max_snap_distance: float) -> None:
        """Add the ego at ``ego`` on ``route``; ``lane_index``: SUMO lane id → its index on its edge. A route
        without lane ids starts on the car lane nearest its first point (within ``max_snap_distance`` m)."""
        if _TYPE not in libsumo.vehicletype.getIDList():  # once per simulation, for all its egos
            libsumo.vehicletype.copy("DEFAULT_VEHTYPE", _TYPE)
            libsumo.vehicletype.setLength(_TYPE, self.geometry.length)
            libsumo.vehicletype.setWidth(_TYPE, self.geometry.width)
        first_lane = next((lane for lane in route.lanes if not lane.startswith(":")), None)
        if first_lane is None:  # a hand-made Route without lane ids
            first_lane, _ = self.graph.locate(route.points[0], ego.yaw, max_snap_distance)
        edges = self._edges(route)
        libsumo.route.add(f"{self.vehicle}_route", edges if edges else [self.graph.edge_of[first_lane]])
        libsumo.vehicle.add(self.vehicle, f"{self.vehicle}_route", typeID=_TYPE, departLane=str(lane_index[first_lane]),
                            departPos="0", departSpeed="0")
        libsumo.vehicle.setSpeedMode(self.vehicle, 0)
        libsumo.vehicle.setLaneChangeMode(self.vehicle, 0)
        self.move(ego)

    def follow(self, route: Route) -> bool:
        """Give SUMO the ego's (extended) route; False while the ego is inside a junction or off its route,
        where SUMO takes no new route (it must start on the vehicle's edge)."""
        edges = self._edges(route)
        current = libsumo.vehicle.getRoadID(self.vehicle)
        if current not in edges:
            return False
        try:
            libsumo.vehicle.setRoute(self.vehicle, edges[edges.index(current):])
        except libsumo.TraCIException:
            return False
        return True

    def front(self, ego: EgoState) -> tuple[float, float]:
        """The ego's front bumper centre: where SUMO places it, and the centre of the perception radius."""
        half = self.geometry.length / 2
        return ego.x + half * math.cos(ego.yaw), ego.y + half * math.sin(ego.yaw)

    def move(self, ego: EgoState) -> None:
        front_x, front_y = self.front(ego)
        # angle clockwise from north in degrees
        libsumo.vehicle.moveToXY(self.vehicle, "", -1, front_x, front_y, 90.0 - math.degrees(ego.yaw),
                                 keepRoute=2, matchThreshold=MATCH_RADIUS)
        libsumo.vehicle.setSpeed(self.vehicle, max(ego.speed, 0.0))

    def _edges(self, route: Route) -> list[str]:
        """The SUMO edges of the route's lanes, junctions left out, in order."""
        edges: list[str] = []
        for lane in route.lanes:
            edge = self.graph.edge_of.get(lane)
            if edge is not None and not lane.startswith(":") and (not edges or edges[-1] != edge):
                edges.append(edge)
        return edges
