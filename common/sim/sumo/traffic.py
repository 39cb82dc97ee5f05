"""Background traffic: NPC vehicles and pedestrians at a seeded density that holds through long episodes.

Agents are placed straight into the running SUMO simulation (no randomTrips/duarouter subprocess, which
costs about a second per town): a vehicle on a random car lane, weighted by lane length, driving a SUMO
shortest route to a random far edge; a pedestrian on a random sidewalk walking to another. Nothing is
placed within ``clearance`` metres of the ego's start (Roach keeps 10 m). Agents that arrive are replaced
each ``replenish`` call, so the count holds however long the episode runs; so are NPCs that have stood
``patience`` seconds (``remove_stuck``), which ends gridlocks and junction deadlocks with the ego, and so are
pedestrians that SUMO says walk but that have not moved for as long. All draws come from the
generator handed in, so a seed gives the same traffic.

NoCrash levels (``../shared/notes/roach_facts.md`` §5): empty, regular, dense, with the CARLA counts for
Town01/Town02; for other towns the Town01 counts are scaled by car-lane length.
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
from collections.abc import Collection
from pathlib import Path
from typing import Literal

import libsumo
import numpy as np

from common.sim.routes import point_at
from common.sim.sumo.world_config import TrafficConfig  # re-exported: the settings live apart from SUMO

NOCRASH_TRAFFIC: dict[str, dict[str, tuple[int, int]]] = {
    "empty": {"Town01": (0, 0), "Town02": (0, 0)},
    "regular": {"Town01": (20, 50), "Town02": (15, 50)},
    "dense": {"Town01": (100, 250), "Town02": (70, 150)},
}
"""(vehicles, pedestrians) per NoCrash traffic level and CARLA town."""

TOWN01_CAR_LANE_LENGTH = 4956.0
"""Total length of Town01's car lanes as netconvert 1.28 imports the .xodr [m] (measured; scales other towns)."""

ROACH_TRAINING_TRAFFIC: dict[str, tuple[tuple[int, int], tuple[int, int]]] = {
    "Town01": ((0, 150), (0, 300)),
    "Town02": ((0, 100), (0, 200)),
    "Town03": ((0, 120), (0, 120)),
    "Town04": ((0, 160), (0, 160)),
    "Town05": ((0, 160), (0, 160)),
    "Town06": ((0, 160), (0, 160)),
}
"""Roach's training ranges [low, high) of vehicles and pedestrians, drawn per episode."""


def nocrash_traffic(level: Literal["empty", "regular", "dense"], town: str, car_lane_length: float) -> tuple[int, int]:
    """(vehicles, pedestrians) of a NoCrash level; a non-CARLA town gets Town01's density per lane metre."""
    if level not in NOCRASH_TRAFFIC:
        raise ValueError(f"unknown NoCrash traffic level {level!r}; use one of {', '.join(NOCRASH_TRAFFIC)}")
    counts = NOCRASH_TRAFFIC[level]
    if town in counts:
        return counts[town]
    scale = car_lane_length / TOWN01_CAR_LANE_LENGTH
    vehicles, pedestrians = counts["Town01"]
    return round(vehicles * scale), round(pedestrians * scale)


def vehicle_type_file(config: TrafficConfig) -> Path:
    """A SUMO additional file that sets the junction behaviour of the NPC type (``--additional-files``):
    SUMO only reads junction-model parameters from type definitions, not through TraCI. Named by its
    content and written atomically, so parallel worlds share it safely."""
    text = (f'<additional>\n    <vType id="{config.vehicle_type}" jmCrossingGap="{config.crossing_gap:g}" '
            f'impatience="{config.impatience:g}"/>\n</additional>\n')
    digest = hashlib.sha1(text.encode()).hexdigest()[:12]
    path = Path(tempfile.gettempdir()) / f"planrl-npc-type-{digest}.add.xml"
    if not path.is_file():
        handle, partial = tempfile.mkstemp(dir=path.parent, suffix=".partial")
        with os.fdopen(handle, "w") as file:
            file.write(text)
        os.replace(partial, path)
    return path


class Traffic:
    """Keeps ``vehicles`` NPC vehicles and ``pedestrians`` pedestrians in the running simulation."""

    def __init__(
        self,
        car_lanes: dict[str, tuple[np.ndarray, float]],
        sidewalks: dict[str, tuple[np.ndarray, float]],
        rng: np.random.Generator,
        config: TrafficConfig = TrafficConfig(),
    ) -> None:
        """``car_lanes`` and ``sidewalks``: lane id → (centre-line points, length) of normal edges."""
        self.config = config
        self.rng = rng
        self._car_lanes = [(lane, shape, length) for lane, (shape, length) in car_lanes.items() if length > 12.0]
        self._sidewalks = [(lane, shape, length) for lane, (shape, length) in sidewalks.items() if length > 6.0]
        self._car_weights = _weights(self._car_lanes)
        self._walk_weights = _weights(self._sidewalks)
        self.vehicles = 0
        self.pedestrians = 0
        self._next_vehicle = 0
        self._next_pedestrian = 0
        self._avoid = np.zeros((1, 2))
        self._frozen: dict[str, tuple[float, float, float]] = {}
        """Person → (x, y, simulation time): where it was and since when SUMO has said it walks there."""

    def spawn(self, vehicles: int, pedestrians: int, avoid_xy, ego_ids: Collection[str] = ("ego",)) -> None:
        """Fill the town up to the given counts, keeping ``clearance`` from ``avoid_xy``: the (2,) start of
        the ego or the (K, 2) starts of K egos (vehicles ``ego_ids``, not counted as NPCs)."""
        if vehicles < 0 or pedestrians < 0:
            raise ValueError(f"traffic counts must be non-negative, got {vehicles} vehicles, {pedestrians} pedestrians")
        if vehicles and not self._car_lanes:
            raise ValueError("this town has no car lane long enough to place vehicles on")
        if pedestrians and not self._sidewalks:
            raise ValueError("this town has no sidewalks; ask for 0 pedestrians")
        self.vehicles, self.pedestrians = vehicles, pedestrians
        self._avoid = np.asarray(avoid_xy, dtype=float).reshape(-1, 2)
        self.replenish(ego_ids)

    def replenish(self, ego_ids: str | Collection[str]) -> None:
        """Add agents for those that arrived or could not be inserted; ``ego_ids``: the egos' vehicles (one id
        or several), which are not NPCs."""
        egos = {ego_ids} if isinstance(ego_ids, str) else set(ego_ids)
        present = libsumo.vehicle.getIDCount() - len(egos.intersection(libsumo.vehicle.getIDList()))
        missing = self.vehicles - present - len(libsumo.simulation.getPendingVehicles())
        for _ in range(max(missing, 0) * 3):
            if missing <= 0:
                break
            missing -= self._add_vehicle()
        missing = self.pedestrians - libsumo.person.getIDCount()
        for _ in range(max(missing, 0) * 3):
            if missing <= 0:
                break
            missing -= self._add_pedestrian()

    def remove_stuck(self, ego_ids: str | Collection[str]) -> list[str]:
        """Take out the NPCs that have stood ``patience`` seconds, and the persons that SUMO has reported
        walking for as long without their moving; returns their ids.

        Such a person is a SUMO glitch, not a walker waiting (those report speed 0): one that SUMO had
        moved 21 m across a crossing in 1.5 s then stood for good at the start of a sidewalk, reporting
        its walking speed and no waiting time (Town03, on a corner the ego's right turn clips: the ego
        waited for it until it was blocked).
        """
        egos = {ego_ids} if isinstance(ego_ids, str) else set(ego_ids)
        stuck = [vehicle for vehicle in libsumo.vehicle.getIDList()
                 if vehicle not in egos and libsumo.vehicle.getWaitingTime(vehicle) >= self.config.patience]
        for vehicle in stuck:
            libsumo.vehicle.remove(vehicle)
        now, frozen = libsumo.simulation.getTime(), {}
        for person in libsumo.person.getIDList():
            x, y = libsumo.person.getPosition(person)
            since = self._frozen.get(person)
            if libsumo.person.getSpeed(person) < 0.1 or since is None or math.hypot(x - since[0], y - since[1]) > 0.1:
                since = (x, y, now)
            elif now - since[2] >= self.config.patience:
                libsumo.person.remove(person)
                stuck.append(person)
                continue
            frozen[person] = since
        self._frozen = frozen
        return stuck

    def _place(self, lanes, weights, margin: float) -> tuple[str, float, np.ndarray] | None:
        lane, shape, length = lanes[int(self.rng.choice(len(lanes), p=weights))]
        position = float(self.rng.uniform(margin, length - margin))
        xy = point_at(shape, position)
        if len(self._avoid) and np.linalg.norm(xy - self._avoid, axis=1).min() < self.config.clearance:
            return None
        return lane, position, xy

    def _add_vehicle(self) -> bool:
        placed = self._place(self._car_lanes, self._car_weights, 5.0)
        if placed is None:
            return False
        lane, position, xy = placed
        for _ in range(4):
            target, target_shape, _ = self._car_lanes[int(self.rng.choice(len(self._car_lanes), p=self._car_weights))]
            if np.linalg.norm(target_shape[-1] - xy) >= self.config.min_trip_distance:
                break
        edge, index = lane.rsplit("_", 1)
        edges = libsumo.simulation.findRoute(edge, target.rsplit("_", 1)[0]).edges
        if len(edges) < 2:
            return False
        name = f"v{self._next_vehicle}"
        self._next_vehicle += 1
        libsumo.route.add(f"r_{name}", edges)
        libsumo.vehicle.add(
            name, f"r_{name}", typeID=self.config.vehicle_type, depart="now", departLane=index,
            departPos=f"{position:.2f}", departSpeed="0",
        )
        return True

    def _add_pedestrian(self) -> bool:
        placed = self._place(self._sidewalks, self._walk_weights, 1.0)
        if placed is None:
            return False
        lane, position, xy = placed
        target = self._sidewalks[int(self.rng.choice(len(self._sidewalks), p=self._walk_weights))][0]
        edge, target_edge = lane.rsplit("_", 1)[0], target.rsplit("_", 1)[0]
        if edge == target_edge:
            return False
        stages = libsumo.simulation.findIntermodalRoute(edge, target_edge, departPos=position)
        if not stages or not any(stage.edges for stage in stages):
            return False
        name = f"p{self._next_pedestrian}"
        self._next_pedestrian += 1
        libsumo.person.add(name, edge, position, typeID=self.config.pedestrian_type)
        for stage in stages:
            libsumo.person.appendStage(name, stage)
        return True


def _weights(lanes) -> np.ndarray:
    lengths = np.array([length for _, _, length in lanes], dtype=float)
    return lengths / lengths.sum() if len(lengths) else lengths
