"""What the ego perceives after a step: the agents around it and the lights and stop signs ahead.

Agents come from libsumo context subscriptions on the ego (``subscribe_agents``), so SUMO gathers only
those within the perception radius; those on another level (a bridge over the ego's road) are left out. SUMO files a person moved off its pedestrian network under the edge
it left, however far away, and the subscription gathers persons by the edges near the ego, so walkers
held in place (``World.hold_pedestrian``) are read one by one instead (a person moved there with
``libsumo.person.moveToXY`` alone would be missing from the snapshot, so from the BEV, the hazard rule
and the collision check). ``on_road`` is true for a walker on a crossing by SUMO's edge, or whose centre
is on a car lane by position (``TownIndex.road_surface``): imported towns' walking areas overlap turning
lanes, and SUMO's lane type would hide walkers standing there.

An ego just moved to a new start (``World.replace_ego``) has no subscription results there yet: SUMO
moves it on the next step. Its first snapshot reads the agents around its new place by a scan of every
vehicle and person instead (``scan_agents``, the same variables; that frame cannot tell a bridge, as the
ego's height there is not known yet).

A light is shown in the colour of the link the ego's route takes through it (the straight-on link when
the route does not pass it); a stop sign is "stop" while the ego still owes it a stop.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from collections.abc import Callable, Iterable

import libsumo
import numpy as np
from libsumo import constants as tc

from common.sim.rules import StopLine
from common.sim.state import Boxes, Route, Signal, SignalState
from common.sim.sumo.town_index import TownIndex
from common.sim.sumo.walkers import Walker
from common.vehicle import EgoState

_VEHICLE_VARS = (tc.VAR_POSITION3D, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_LENGTH, tc.VAR_WIDTH)
# Not length/width: libsumo 1.28 files those under the person type id (sumo.md A2).
_PERSON_VARS = (tc.VAR_POSITION3D, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_ROAD_ID)
_LEVEL_GAP = 4.0
_LEVEL_GRADE = 0.15
"""An agent more than _LEVEL_GAP above or below the ego, and steeper from it than any road's grade,
is on another level: a bridge over the ego's road (Town04's interchanges), out of its world."""


def subscribe_agents(ego_id: str, radius: float) -> None:
    """Have SUMO report the vehicles and persons within ``radius`` [m] of vehicle ``ego_id`` each step."""
    libsumo.vehicle.subscribeContext(ego_id, tc.CMD_GET_VEHICLE_VARIABLE, radius, _VEHICLE_VARS)
    libsumo.vehicle.subscribeContext(ego_id, tc.CMD_GET_PERSON_VARIABLE, radius, _PERSON_VARS)


def scan_agents(front: tuple[float, float], radius: float) -> dict[str, dict[int, object]]:
    """The vehicles and persons within ``radius`` of ``front``, read one by one, in the form of
    ``subscribe_agents``' results (for an ego whose subscription still looks around its old place)."""
    found: dict[str, dict[int, object]] = {}
    for domain, variables in ((libsumo.vehicle, _VEHICLE_VARS), (libsumo.person, _PERSON_VARS)):
        for agent in domain.getIDList():
            x, y, z = domain.getPosition3D(agent)
            if math.hypot(x - front[0], y - front[1]) > radius:
                continue
            values: dict[int, object] = {tc.VAR_POSITION3D: (x, y, z), tc.VAR_ANGLE: domain.getAngle(agent),
                                         tc.VAR_SPEED: domain.getSpeed(agent)}
            if tc.VAR_LENGTH in variables:
                values[tc.VAR_LENGTH], values[tc.VAR_WIDTH] = domain.getLength(agent), domain.getWidth(agent)
            else:
                values[tc.VAR_ROAD_ID] = domain.getRoadID(agent)
            found[agent] = values
    return found


def read_agents(
    ego_id: str, town: TownIndex, held: Iterable[str], front: tuple[float, float], radius: float,
    person_size: tuple[float, float], found: dict[str, dict[int, object]] | None = None,
) -> tuple[Boxes, Boxes, list[Walker]]:
    """Vehicles (NPCs and other egos) and pedestrians near the ego, sorted by id, and the walkers of SUMO's
    pedestrian network among them (for ``WalkerYield``). ``held``: ids of held walkers, reported when within
    ``radius`` of ``front``, the ego's front bumper; ``person_size``: (length, width) of the pedestrian type
    [m]; ``found``: the agents as ``scan_agents`` gives them, instead of the ego's subscription results."""
    vehicle_rows, persons, walkers = [], {}, []
    if found is None:
        found = libsumo.vehicle.getContextSubscriptionResults(ego_id)
    ego_z = found.get(ego_id, {}).get(tc.VAR_POSITION3D, (0.0, 0.0, 0.0))[2]
    for agent, values in found.items():
        if agent == ego_id or tc.VAR_POSITION3D not in values:
            continue  # the ego itself, or the person-type entry of the libsumo size bug
        (x, y, z), angle, speed = values[tc.VAR_POSITION3D], values[tc.VAR_ANGLE], values[tc.VAR_SPEED]
        rise = abs(z - ego_z)
        if rise > _LEVEL_GAP and rise > _LEVEL_GRADE * math.hypot(x - front[0], y - front[1]):
            continue
        yaw = math.radians(90.0 - angle)
        if tc.VAR_LENGTH in values:
            length, width = values[tc.VAR_LENGTH], values[tc.VAR_WIDTH]
            # front bumper → box centre
            vehicle_rows.append((agent, x - length / 2 * math.cos(yaw), y - length / 2 * math.sin(yaw), yaw, speed, length, width))
        else:
            persons[agent] = (agent, x, y, yaw, speed, values[tc.VAR_ROAD_ID] in town.crossings)
            walkers.append(Walker(agent, x, y, yaw, values[tc.VAR_ROAD_ID]))
    front_x, front_y = front
    for person in held:
        x, y = libsumo.person.getPosition(person)
        if math.hypot(x - front_x, y - front_y) <= radius:
            yaw = math.radians(90.0 - libsumo.person.getAngle(person))
            on_crossing = libsumo.person.getRoadID(person) in town.crossings
            persons[person] = (person, x, y, yaw, libsumo.person.getSpeed(person), on_crossing)
    vehicle_rows.sort()
    pedestrians = _person_boxes(sorted(persons.values()), person_size)
    # Where the walker stands decides, not SUMO's lane type: imported walking areas overlap car lanes.
    pedestrians.on_road[:] |= town.road_surface.contains(pedestrians.xy)
    return _boxes(vehicle_rows), pedestrians, walkers


def read_signals(
    town: TownIndex, route: Route, ego: EgoState, distance_along: float, radius: float, ego_length: float,
    owes_stop: Callable[[str], bool],
) -> tuple[tuple[Signal, ...], list[StopLine], list[StopLine]]:
    """Signals whose stop line is within ``radius`` [m] of the ego, and the red and stop lines the rules
    test this step. ``distance_along``: the ego's progress on ``route`` [m]; ``owes_stop``: whether the
    ego still owes a stop at the stop line ending a lane (``RuleChecker.owes_stop``)."""
    position = np.array([ego.x, ego.y])
    ahead = route_lanes_ahead(route, distance_along, radius, ego_length)
    signals, red_lines, stop_lines = [], [], []
    states: dict[str, str] = {}
    near_lights = np.flatnonzero(np.linalg.norm(town.light_middles - position, axis=1) < radius)
    for k in near_lights:
        light = town.lights[k]
        if light.tls not in states:
            states[light.tls] = libsumo.trafficlight.getRedYellowGreenState(light.tls)
        route_pos = ahead.get(light.stop.lane)
        link = light.default_link if route_pos is None else light.link_by_next.get(route_pos[1], light.default_link)
        colours = states[light.tls]
        state = _light_state(colours[link]) if link < len(colours) else "off"
        affects, distance = _along(route_pos, distance_along)
        signals.append(Signal("light", light.stop.line, state, affects, distance, light.stop))
        if state == "red":
            red_lines.append(light.stop)
    for k in np.flatnonzero(np.linalg.norm(town.stop_middles - position, axis=1) < radius):
        stop = town.stops[k]
        affects, distance = _along(ahead.get(stop.lane), distance_along)
        # As the rules stood before this step: one step late at most.
        state: SignalState = "stop" if owes_stop(stop.lane) else "off"
        signals.append(Signal("stop_sign", stop.line, state, affects, distance, stop))
        stop_lines.append(stop)
    return tuple(signals), red_lines, stop_lines


def route_lanes_ahead(route: Route, distance_along: float, reach: float, behind: float) -> dict[str, tuple[float, str]]:
    """Lane → (route arc length of its end, the lane after it) for the route's lanes ending from
    ``behind`` metres before ``distance_along`` to ``reach`` metres after it."""
    ahead = {}
    limit = distance_along + reach
    first = bisect.bisect_left(route.lane_ends, distance_along - behind)
    for k in range(first, len(route.lanes)):
        lane, end = route.lanes[k], route.lane_ends[k]
        if end > limit:
            break
        if lane not in ahead:
            ahead[lane] = (end, route.lanes[k + 1] if k + 1 < len(route.lanes) else "")
    return ahead


def _along(route_pos, distance_along: float) -> tuple[bool, float]:
    if route_pos is None or route_pos[0] < distance_along:
        return False, math.inf
    return True, float(route_pos[0] - distance_along)


def _light_state(char: str) -> SignalState:
    if char in "Gg":
        return "green"
    if char in "yYu":
        return "yellow"
    if char in "rRs":
        return "red"
    return "off"


def _boxes(rows) -> Boxes:
    if not rows:
        return Boxes.empty()
    ids, x, y, yaw, speed, length, width = zip(*rows)
    return Boxes(tuple(ids), np.stack([x, y], axis=1), np.array(yaw), np.array(speed), np.array(length), np.array(width))


def _person_boxes(rows, size: tuple[float, float]) -> Boxes:
    if not rows:
        return dataclasses.replace(Boxes.empty(), on_road=np.zeros(0, bool))
    ids, x, y, yaw, speed, on_road = zip(*rows)
    n = len(ids)
    return Boxes(
        tuple(ids), np.stack([x, y], axis=1), np.array(yaw), np.array(speed),
        np.full(n, size[0]), np.full(n, size[1]), np.array(on_road, bool),
    )
