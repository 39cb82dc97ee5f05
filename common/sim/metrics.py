"""CARLA Leaderboard-style scores: a record per driven route and a suite summary with the paper's columns.

Per route (``../shared/notes/roach_facts.md`` §6): route completion RC ∈ [0, 100] %; infraction penalty
IP = 0.50^pedestrian · 0.60^vehicle · 0.65^static · 0.70^red light · 0.80^stop sign collisions/infractions;
driving score DS = RC · IP; success (Roach's NoCrash rule) = route completed with no collision of any kind.
Route deviation, blocked and timeout end a route without a penalty factor.

Per-km rates use the pooled convention of Leaderboard 2.x: the count summed over routes divided by the
kilometres driven summed over routes, km_i = RC_i/100 × route length_i (the LB1.0 definition of km_i), with
at least 1 m in total. (LB1.0 instead sums per-route rates, and Roach averages them; both blow up on
routes with little progress.) "Collisions others" are static/layout collisions, which here means leaving
the drivable area.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from common.sim.state import Snapshot, StepEvents

PENALTY = {
    "collisions_pedestrian": 0.50,
    "collisions_vehicle": 0.60,
    "collisions_static": 0.65,
    "red_lights": 0.70,
    "stop_signs": 0.80,
}
"""Multiplicative infraction penalty per event (Leaderboard v1)."""


_RECORD_NAMES = {"collision_pedestrian": "collisions_pedestrian", "collision_vehicle": "collisions_vehicle",
                 "collision_static": "collisions_static", "red_light": "red_lights", "stop_sign": "stop_signs",
                 "blocked": "blocked", "route_deviation": "route_deviations", "timeout": "timeouts"}
"""StepEvents field -> the leaderboard's name of its count."""

ENDINGS = ("completed", "blocked", "route_deviation", "timeout")
"""What ends a leaderboard route (``RouteRecord.ended_by``); "" when none did (a step limit, or still running)."""


def town_label(town: str) -> str:
    """A town's short name for records and captions: CARLA towns are map paths (".../Town01.xodr" -> "Town01")."""
    name = Path(str(town)).name
    for suffix in (".xodr", ".net.xml"):
        name = name.removesuffix(suffix)
    return name


def ends_route(events: StepEvents) -> bool:
    """Leaderboard evaluation ends a route on completion, blockage, deviation or timeout, not on collisions."""
    return events.route_completed or events.blocked or events.route_deviation or events.timeout


@dataclasses.dataclass(frozen=True)
class Infraction:
    """One infraction where it happened, so a failed route can be looked up on the map."""

    kind: str
    """A ``PENALTY`` key, "blocked", "route_deviations" or "timeouts"."""
    time: float
    """Simulated seconds since the route's start [s]."""
    x: float
    """The ego's position in the town's net coordinates [m]."""
    y: float
    actor: str = ""
    """The vehicle or pedestrian hit, for collisions with one."""
    speed: float | None = None
    """The ego's speed then [m/s]: a walker that walks into a standing ego and one the ego runs into look
    alike otherwise. None in records written before it was kept."""


@dataclasses.dataclass(frozen=True)
class RouteRecord:
    """The outcome of one route."""

    route_id: str
    town: str
    route_length: float
    """[m]."""
    route_completion: float
    """[%] of the route driven, 100 when completed."""
    infraction_penalty: float
    driving_score: float
    """route_completion × infraction_penalty [%]."""
    success: bool
    collisions_pedestrian: int
    collisions_vehicle: int
    collisions_static: int
    red_lights: int
    stop_signs: int
    blocked: int
    route_deviations: int
    timeouts: int
    km_driven: float
    """route_completion/100 × route length [km]."""
    duration: float
    """Simulated seconds [s]."""
    ended_by: str = ""
    """One of ``ENDINGS``; "step_limit" when the env's ``max_episode_steps`` cut the route, "failed" when it
    could not be driven, "" while it runs."""
    infractions: tuple[Infraction, ...] = ()
    """Every counted event in order, with its position."""
    route_index: int = 0
    """The route's place in its suite."""
    repetition: int = 0
    """Which drive of the route: each repetition has its own traffic seed."""
    failure: str = ""
    """Why the route could not be driven; "" when it was."""
    episode_return: float = 0.0
    """The env's rewards summed over the route ("return" in files)."""
    steps: int = 0
    """Env steps driven ("length" in files)."""


_FILE_NAMES = {"episode_return": "return", "steps": "length"}
"""RouteRecord field -> its key in files and on the wire, where the names are older than the fields."""


def record_to_dict(record: RouteRecord, flat: bool = True) -> dict[str, Any]:
    """The record as JSON and the wire carry it: ``success`` as 0/1, the infractions as a JSON list of
    {kind, time, x, y, actor}, as text when ``flat`` (wire messages hold scalars only)."""
    data = {"route_index": record.route_index, "repetition": record.repetition}
    for field in dataclasses.fields(RouteRecord):
        if field.name not in data:
            data[_FILE_NAMES.get(field.name, field.name)] = getattr(record, field.name)
    data["success"] = int(record.success)
    infractions = [dataclasses.asdict(infraction) for infraction in record.infractions]
    data["infractions"] = json.dumps(infractions) if flat else infractions
    return data


def record_from_dict(data: Mapping[str, Any]) -> RouteRecord:
    """A record from ``record_to_dict``'s form, flat or not (keys it does not know are ignored; a file
    older than repetitions has none: 0)."""
    fields = {field.name: field for field in dataclasses.fields(RouteRecord)}
    values = {name: data[_FILE_NAMES.get(name, name)] for name in fields if _FILE_NAMES.get(name, name) in data}
    infractions = values.get("infractions", ())
    infractions = json.loads(infractions) if isinstance(infractions, str) else infractions
    values["infractions"] = tuple(Infraction(**infraction) for infraction in infractions)
    values["success"] = bool(values.get("success", False))
    return RouteRecord(**values)


class RouteRecorder:
    """Counts one route's events and rewards step by step; ``record()`` scores it."""

    def __init__(self, route_id: str, town: str, route_length: float, route_index: int = 0,
                 repetition: int = 0) -> None:
        self.route_id, self.town, self.route_length = route_id, town_label(town), route_length
        self.route_index, self.repetition = route_index, repetition
        self.episode_return, self.steps = 0.0, 0
        self.counts = dict.fromkeys((*PENALTY, "blocked", "route_deviations", "timeouts"), 0)
        self.completion = 0.0
        self.completed = False
        self.duration = 0.0
        self.ended_by = ""
        self.infractions: list[Infraction] = []

    def add(self, snapshot: Snapshot, reward: float = 0.0) -> None:
        """One step's snapshot and the reward the env gave for it."""
        self.episode_return += reward
        self.steps += 1
        events, ego, time = snapshot.events, snapshot.ego, snapshot.time
        for name, actor in events.fired():
            kind = _RECORD_NAMES[name]
            self.counts[kind] += 1
            self.infractions.append(Infraction(kind, round(float(time), 2), round(float(ego.x), 2),
                                               round(float(ego.y), 2), str(actor), round(float(ego.speed), 2)))
        self.completion = max(self.completion, snapshot.progress.completion)
        self.completed = self.completed or events.route_completed
        self.duration = snapshot.time
        if not self.ended_by:
            for ending, fired in zip(ENDINGS, (events.route_completed, events.blocked, events.route_deviation,
                                               events.timeout)):
                if fired:
                    self.ended_by = ending
                    break

    def cut(self) -> None:
        """The env's step limit ended the route (when nothing else did on that step)."""
        self.ended_by = self.ended_by or "step_limit"

    def record(self) -> RouteRecord:
        """The route scored so far."""
        completion = 100.0 if self.completed else 100.0 * min(self.completion, 1.0)
        penalty = 1.0
        for name, factor in PENALTY.items():
            penalty *= factor ** self.counts[name]
        collided = self.counts["collisions_pedestrian"] + self.counts["collisions_vehicle"] + self.counts["collisions_static"]
        return RouteRecord(
            route_id=self.route_id,
            town=self.town,
            route_length=self.route_length,
            route_completion=completion,
            infraction_penalty=penalty,
            driving_score=completion * penalty,
            success=self.completed and collided == 0,
            **self.counts,
            km_driven=completion / 100.0 * self.route_length / 1000.0,
            duration=self.duration,
            ended_by=self.ended_by,
            infractions=tuple(self.infractions),
            route_index=self.route_index,
            repetition=self.repetition,
            episode_return=self.episode_return,
            steps=self.steps,
        )


@dataclasses.dataclass(frozen=True)
class SuiteSummary:
    """The paper's table columns over a suite of routes (headers and formats: common.results.PAPER_COLUMNS)."""

    routes: int
    success_rate: float
    """[%]."""
    driving_score: float
    """Mean over routes [%]."""
    route_completion: float
    """Mean over routes [%]."""
    infraction_penalty: float
    """Mean over routes."""
    collisions_others_per_km: float
    collisions_pedestrian_per_km: float
    collisions_vehicle_per_km: float
    red_lights_per_km: float
    agent_blocked_per_km: float
    km_driven: float
    """Total [km]."""


def summarize(records: list[RouteRecord]) -> SuiteSummary:
    if not records:
        raise ValueError("a suite summary needs at least one route record")
    n = len(records)
    km = max(sum(r.km_driven for r in records), 0.001)

    def per_km(name: str) -> float:
        return sum(getattr(r, name) for r in records) / km

    return SuiteSummary(
        routes=n,
        success_rate=100.0 * sum(r.success for r in records) / n,
        driving_score=sum(r.driving_score for r in records) / n,
        route_completion=sum(r.route_completion for r in records) / n,
        infraction_penalty=sum(r.infraction_penalty for r in records) / n,
        collisions_others_per_km=per_km("collisions_static"),
        collisions_pedestrian_per_km=per_km("collisions_pedestrian"),
        collisions_vehicle_per_km=per_km("collisions_vehicle"),
        red_lights_per_km=per_km("red_lights"),
        agent_blocked_per_km=per_km("blocked"),
        km_driven=sum(r.km_driven for r in records),
    )
