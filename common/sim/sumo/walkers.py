"""Walkers that wait for the ego instead of walking into it.

SUMO's walkers do not look at a car standing on their crossing or walking area: they walk through it
(``../shared/notes/sumo.md`` A3), and the ego stopped across a crossing was hit by a whole group at the
pedestrian green. CARLA's walkers wait while a vehicle is near their way. So each step, before SUMO
moves them, walkers near the ego are paused (``person.setSpeed(0)``) that either

- would step into the ego's box within ``lookahead`` metres of walking, or
- stand within ``kerb_distance`` of the crossing they walk onto next while the ego's box covers it (so
  they wait at the kerb, off the car surface, rather than beside the car, where the ego's hazard rule
  would in turn wait for them);

and resumed (``setSpeed(-1)``, their own speed) once neither holds. A walker paused beside a standing
ego on a crossing for ``slide_delay`` walks around it, as people step around a car across their
crossing: it slides along the ego's box, kept at its distance, towards the side its heading leans to
(``person.moveToXY`` on its crossing, so SUMO keeps it on the pedestrian network; on a walking area
SUMO re-maps such a move unpredictably, so walkers there only wait). Without that the ego,
whose hazard rule waits for a walker next to its front, and the walker waiting for the ego would block
each other. A walker ahead of the ego's centre that has waited ``max_wait`` seconds for an ego that
stood still all that time has gone round it: SUMO cannot walk it round a car on a walking area, so it is
taken out of the town (``Traffic.replenish`` adds another elsewhere, as for the NPCs ``remove_stuck``
takes out). It used to walk on through the ego's body, so an ego that waited for it, as its hazard rule or
an emergency brake asks, was charged a pedestrian collision for waiting.
"""

from __future__ import annotations

import dataclasses
import math

import libsumo
import numpy as np

from common.sim.state import EgoState
from common.sim.sumo.world_config import WalkerYieldConfig  # re-exported: the settings live apart from SUMO


@dataclasses.dataclass(frozen=True)
class Walker:
    """A walker as the world read it this step."""

    id: str
    x: float
    y: float
    yaw: float
    road: str
    """SUMO edge it walks on (a crossing or walking area id starts with ':')."""


class WalkerYield:
    """Pauses and resumes SUMO walkers around the ego; one per world, ``reset`` per episode."""

    def __init__(self, crossings: dict[str, tuple[np.ndarray, float]], walker_width: float,
                 config: WalkerYieldConfig = WalkerYieldConfig()) -> None:
        """``crossings``: crossing edge id → (centre-line points, width)."""
        self.config = config
        self._half_walker = walker_width / 2
        self._crossings = {edge: (_densify(shape, 0.5), width / 2) for edge, (shape, width) in crossings.items()}
        self._paused: dict[str, float] = {}
        """Walker → the time it was paused."""
        self._still_since = 0.0
        """When the ego last stood up from ``standing_speed``."""
        self.resumed: list[str] = []
        """Walkers let go by the last ``update`` (a town with several egos pauses them again for another)."""

    def reset(self) -> None:
        self._paused.clear()
        self._still_since = 0.0

    @property
    def paused(self) -> frozenset[str]:
        return frozenset(self._paused)

    def update(self, time: float, ego: EgoState, length: float, width: float, walkers: list[Walker],
               step: float = 0.1) -> None:
        """Pause the walkers that would walk into the ego (at its pose for the coming step), resume the rest."""
        self.resumed = []
        if not self.config.enabled:
            return
        cfg = self.config
        standing = ego.speed < cfg.standing_speed
        if not standing:
            self._still_since = time
        present = set()
        for walker in walkers:
            if math.hypot(walker.x - ego.x, walker.y - ego.y) > cfg.radius:
                continue
            present.add(walker.id)
            wait = self._must_wait(walker, ego, length, width)
            since = self._paused.get(walker.id)
            ahead = (walker.x - ego.x) * math.cos(ego.yaw) + (walker.y - ego.y) * math.sin(ego.yaw) > 0.0
            if wait and ahead and since is not None and min(time - since, time - self._still_since) >= cfg.max_wait:
                # Ahead of the ego, where its hazard rule may wait for the walker in turn: it goes round.
                # Behind it the ego waits for something else: no deadlock.
                del self._paused[walker.id]
                try:
                    libsumo.person.remove(walker.id)
                except libsumo.TraCIException:
                    pass  # another ego of the town took it out this step
                continue
            if wait and since is None:
                try:
                    libsumo.person.setSpeed(walker.id, 0.0)
                except libsumo.TraCIException:
                    continue  # another ego of the town took it out this step
                self._paused[walker.id] = time
            elif not wait and since is not None:
                self._resume(walker.id)
            elif wait and time - since >= cfg.slide_delay and standing and walker.road in self._crossings:
                self._slide(walker, ego, length, width, cfg.slide_speed * step)
        for person in [p for p in self._paused if p not in present]:  # walked out of view: let it go
            self._resume(person)

    def _resume(self, person: str) -> None:
        del self._paused[person]
        self.resumed.append(person)
        try:
            libsumo.person.setSpeed(person, -1.0)  # back to its own speed
        except libsumo.TraCIException:
            pass  # it has left the simulation

    def _slide(self, walker: Walker, ego: EgoState, length: float, width: float, distance: float) -> None:
        """Move the walker ``distance`` along the ego's box outline, the way its heading leans."""
        c, s = math.cos(ego.yaw), math.sin(ego.yaw)
        dx, dy = walker.x - ego.x, walker.y - ego.y
        forward, left = c * dx + s * dy, -s * dx + c * dy
        heading = walker.yaw - ego.yaw
        h_forward, h_left = math.cos(heading), math.sin(heading)
        if abs(forward) - length / 2 > abs(left) - width / 2:
            along = (0.0, math.copysign(1.0, h_left or -left))  # facing the front or back: slide sideways
        else:
            along = (math.copysign(1.0, h_forward or forward), 0.0)  # beside it: slide to front or back
        if math.hypot(max(abs(forward) - length / 2, 0.0), max(abs(left) - width / 2, 0.0)) \
                > self._half_walker + 2 * self.config.margin:
            return  # not beside the ego yet: it waits where it is
        new_forward, new_left = forward + distance * along[0], left + distance * along[1]
        x = ego.x + c * new_forward - s * new_left
        y = ego.y + s * new_forward + c * new_left
        try:
            libsumo.person.moveToXY(walker.id, walker.road, x, y, 90.0 - math.degrees(walker.yaw), 1)
        except libsumo.TraCIException:
            pass  # SUMO found no place for it there: it keeps waiting

    def _must_wait(self, walker: Walker, ego: EgoState, length: float, width: float) -> bool:
        cfg = self.config
        here = np.array([[walker.x, walker.y]])
        now = _box_distance(here, ego, length, width)[0]
        if now <= self._half_walker:
            return False  # already touching: walking on is its way out
        steps = np.arange(0.25, cfg.lookahead + 1e-9, 0.25)[:, None]
        path = here + steps * np.array([math.cos(walker.yaw), math.sin(walker.yaw)])
        ahead = _box_distance(path, ego, length, width)
        if ahead[0] < now and ahead.min() <= self._half_walker + cfg.margin:
            return True  # walking towards the ego and would come within the margin of it
        if walker.road in self._crossings:
            return False  # on the crossing already: only its own path counts
        try:
            following = libsumo.person.getNextEdge(walker.id)
        except libsumo.TraCIException:
            return False
        crossing = self._crossings.get(following)
        if crossing is None:
            return False
        points, half = crossing
        near = np.hypot(*(points - here).T).min() <= half + cfg.kerb_distance
        return bool(near and _in_box(points, ego, length, width, half + cfg.margin).any())


def _box_distance(points: np.ndarray, ego: EgoState, length: float, width: float) -> np.ndarray:
    """Distance of each point from the ego's box, 0 inside [m]."""
    c, s = math.cos(ego.yaw), math.sin(ego.yaw)
    dx, dy = points[:, 0] - ego.x, points[:, 1] - ego.y
    forward = np.maximum(np.abs(c * dx + s * dy) - length / 2, 0.0)
    left = np.maximum(np.abs(-s * dx + c * dy) - width / 2, 0.0)
    return np.hypot(forward, left)


def _in_box(points: np.ndarray, ego: EgoState, length: float, width: float, grow: float) -> np.ndarray:
    """Which points lie in the ego's box grown by ``grow`` on every side."""
    c, s = math.cos(ego.yaw), math.sin(ego.yaw)
    dx, dy = points[:, 0] - ego.x, points[:, 1] - ego.y
    forward, left = c * dx + s * dy, -s * dx + c * dy
    return (np.abs(forward) <= length / 2 + grow) & (np.abs(left) <= width / 2 + grow)


def _densify(shape: np.ndarray, spacing: float) -> np.ndarray:
    """Points along a polyline no more than ``spacing`` apart, its vertices included."""
    shape = np.asarray(shape, dtype=float)
    parts = [shape[:1]]
    for a, b in zip(shape[:-1], shape[1:]):
        n = max(int(math.ceil(np.linalg.norm(b - a) / spacing)), 1)
        parts.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
    return np.concatenate(parts)
