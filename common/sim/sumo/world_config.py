"""The driving world's settings, apart from the SUMO code that reads them, so the env and its
configs load no simulator package (``common.sim.backend``)."""

from __future__ import annotations

import dataclasses

from common.sim.ego import EgoModelConfig
from common.sim.lane_search import RoutesConfig
from common.sim.rules import RulesConfig


@dataclasses.dataclass(frozen=True)
class TrafficConfig:
    """How background agents are placed."""

    clearance: float = 10.0
    """No agent starts within this distance of the ego's start [m] (Roach: 10 m)."""
    min_trip_distance: float = 150.0
    """A vehicle's destination edge is at least this far (straight line) from its start [m]."""
    vehicle_type: str = "DEFAULT_VEHTYPE"
    """SUMO vehicle type of NPCs (passenger car, 5 m × 1.8 m, Krauss car following)."""
    pedestrian_type: str = "DEFAULT_PEDTYPE"
    crossing_gap: float = 3.0
    """NPCs cross a pedestrian crossing unless a walker heading for their path is within this distance
    of it [m] (SUMO's jmCrossingGap, default 10). At SUMO's 10 m a NoCrash-dense walker stream on a busy
    crossing holds turning cars for minutes and the queue behind them locks the town; CARLA's walkers
    instead wait for cars to pass."""
    patience: float = 60.0
    """An NPC that has stood this long is taken out, and replaced elsewhere by ``replenish`` [s]: SUMO's
    jam teleport, but sooner than the ego's blocked rule (90 s), which a deadlocked NPC in front of it
    (one that waits for the standing ego as its junction foe while the ego waits for it) would fire.
    No traffic light holds a car this long. A pedestrian frozen this long is taken out too (``remove_stuck``)."""
    impatience: float = 0.5
    """SUMO impatience of NPCs: after waiting at a minor road they accept gaps that make priority traffic
    brake (0: never, SUMO's default; 1: at the foe's full deceleration)."""

    def __post_init__(self) -> None:
        if self.clearance < 0 or self.min_trip_distance < 0:
            raise ValueError("clearance and min_trip_distance must be non-negative")
        if self.patience <= 0:
            raise ValueError(f"patience must be positive, got {self.patience}")
        if self.crossing_gap < 0 or not 0.0 <= self.impatience <= 1.0:
            raise ValueError(f"crossing_gap must be >= 0 and impatience in [0, 1], got {self.crossing_gap}, "
                             f"{self.impatience}")


@dataclasses.dataclass(frozen=True)
class WalkerYieldConfig:
    """How walkers wait for the ego."""

    enabled: bool = True
    radius: float = 12.0
    """Only walkers this close to the ego's centre are looked at [m]."""
    lookahead: float = 1.5
    """A walker whose next this-many metres of walking enter the ego's box waits [m]."""
    margin: float = 0.3
    """Clearance kept from the ego's box, beyond the walker's half width [m]."""
    kerb_distance: float = 2.0
    """A walker this close to a crossing covered by the ego waits before stepping onto it [m]."""
    slide_delay: float = 1.0
    """A walker paused this long beside an ego slower than ``standing_speed`` walks around it [s]."""
    standing_speed: float = 0.3
    """[m/s]."""
    slide_speed: float = 1.0
    """Walking speed around the ego [m/s]."""
    max_wait: float = 30.0
    """The longest a walker ahead of an ego that does not move waits for it before going round it (it is
    taken out of the town) [s]."""

    def __post_init__(self) -> None:
        if min(self.radius, self.lookahead, self.max_wait) <= 0 or min(self.margin, self.kerb_distance) < 0:
            raise ValueError("walker yield distances and max_wait must be positive (margins non-negative)")


@dataclasses.dataclass(frozen=True)
class WorldConfig:
    """Settings of the driving world."""

    step_length: float = 0.1
    """Simulated time per step [s] (10 Hz, as Roach and the paper)."""
    perception_radius: float = 50.0
    """Agents within this distance of the ego's front bumper (its SUMO position) are reported [m] (the BEV
    reaches 30.4 m ahead)."""
    signal_radius: float = 50.0
    """Lights and stop signs whose stop line is within this distance are reported [m] (Roach: 50)."""
    lateral_resolution: float | None = 0.8
    """SUMO sublane width [m]; None runs the lane model (faster, but blind to lane-straddling egos)."""
    route_extend_remaining: float = 150.0
    """A random route is extended when less than this much of it is left [m]."""
    ego_spacing: float = 30.0
    """With several egos in a town, a random route starts at least this far from the other egos (and
    ``traffic.clearance`` from any vehicle) when one of ``placement_tries`` draws allows it, else at the
    draw farthest from them [m]."""
    placement_tries: int = 20
    """Random routes drawn per ego placement in search of one that starts clear of the others."""
    rules: RulesConfig = RulesConfig()
    routes: RoutesConfig = RoutesConfig()
    traffic: TrafficConfig = TrafficConfig()
    walkers: WalkerYieldConfig = WalkerYieldConfig()
    ego: EgoModelConfig = EgoModelConfig()
    cache_dir: str | None = None
    """Where built towns are kept; None: ``$PLANRL_TOWN_CACHE`` or ``~/.cache/planrl/towns``."""

    def __post_init__(self) -> None:
        if not 0.01 <= self.step_length <= 1.0:
            raise ValueError(f"step_length must be in [0.01, 1] s, got {self.step_length}")
        if self.perception_radius <= 0 or self.signal_radius <= 0:
            raise ValueError("perception_radius and signal_radius must be positive")
        if self.lateral_resolution is not None and not 0.1 <= self.lateral_resolution <= 2.0:
            raise ValueError(f"lateral_resolution must be in [0.1, 2] m or None, got {self.lateral_resolution}")
        if self.route_extend_remaining <= 0:
            raise ValueError("route_extend_remaining must be positive")
        if self.ego_spacing < 0 or self.placement_tries < 1:
            raise ValueError(f"ego_spacing must be >= 0 m and placement_tries >= 1, got {self.ego_spacing}, "
                             f"{self.placement_tries}")
