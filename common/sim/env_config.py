"""EnvConfig: the settings of one PlanRL environment (``common.sim.env`` documents what they do)."""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

from common.control import PidConfig
from common.planning import PlannerConfig
from common.sim.bev import BevConfig
from common.sim.reward import RewardConfig
from common.sim.rule_brake import RuleBrakeConfig
from common.sim.rules import RulesConfig
from common.sim.sumo.world_config import WorldConfig


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """One PlanRL environment: how actions are executed, where it drives and with how much traffic."""

    action_mode: Literal["plan", "control"] = "plan"
    """"plan": [a_lon, a_lat] through planner and PID (the paper); "control": [accel, steer] (Roach)."""
    feasibility_check: bool = True
    """Plan mode: run the kinematic feasibility check (paper §III-D); False is "Ours w/o KF"."""
    rule_brake: bool = False
    """Apply the emergency-brake rule ("+ Rule") before executing each action."""
    mode: Literal["train", "eval"] = "train"
    """Training (random towns and traffic, endless route, training terminations) or evaluation (a suite
    route, fixed traffic, leaderboard ending)."""
    towns: tuple[str, ...] = ("grid_small", "grid_one_lane", "grid_two_lane", "curvy_grid")
    """Training: towns drawn uniformly per episode (``common.sim.sumo.towns`` names or map paths); "carla":
    CARLA's Town01-06 from ``carla_dir`` with Roach's traffic ranges (``common.sim.training_towns``)."""
    vehicles: tuple[int, int] = (0, 80)
    """Training: NPC vehicle count drawn uniformly from [low, high) per episode."""
    pedestrians: tuple[int, int] = (0, 80)
    """Training: pedestrian count drawn uniformly from [low, high) per episode."""
    suite: str = ""
    """Evaluation: route suite name (``common.sim.suites``)."""
    route_index: int = 0
    """Evaluation: entry of the suite driven when reset gives no ``route_index`` option."""
    carla_dir: str = ""
    """The folder of CARLA maps and route files, for CARLA suites (NoCrash, Leaderboard) and "carla"
    training towns; empty: evaluation has none, training looks in $PLANRL_CARLA_DIR, else ../shared/carla."""
    max_episode_steps: int = 0
    """Truncate after this many steps; 0: never (training is endless, evaluation ends on the route)."""
    world: WorldConfig = WorldConfig()
    """The world; its rule thresholds are the training ones (3.5 m deviation, 90 s blocked, no timeout)."""
    evaluation_rules: RulesConfig = RulesConfig(route_deviation_distance=30.0, blocked_time=90.0,
                                                route_timeout=True, idle_time=None, pedestrian_box_scale=None)
    """Rule thresholds in evaluation mode (leaderboard deviation 30 m, Roach's 90 s blocked, route timeout,
    none of training's idle blockage and grown pedestrian boxes)."""
    bev: BevConfig = BevConfig()
    reward: RewardConfig = RewardConfig()
    planner: PlannerConfig = PlannerConfig()
    """Plan mode; its ``feasibility`` flag is overridden by ``feasibility_check``."""
    pid: PidConfig = PidConfig()
    rule: RuleBrakeConfig = RuleBrakeConfig()
    episodes_per_town: int = 200
    """Training with several egos in one town (the vector env, ``common.sim.multi_env``): SUMO restarts,
    with a new town and traffic drawn, once this many episodes have ended in it or it has run
    ``town_steps`` steps, whichever comes first (the other egos' episodes are then truncated). An ego env
    of its own restarts SUMO on every reset, as evaluation does."""
    town_steps: int = 1000
    """The most steps (10 per simulated second; one step moves all its egos) a shared town runs before SUMO
    restarts with a newly drawn one. Without it a town lived until ``episodes_per_town`` episodes had
    ended, and once episodes lasted 2,000 steps that was hundreds of thousands of env steps: a
    CARLA-towns run ran no red light from 700k to 950k steps (Town03 and Town05 have none), then 60 % of
    its episodes ended at one once a restart drew other towns. 1000 steps cost a restart (0.3-3 s on
    CARLA's towns) per 25-50 s of driving."""

    def __post_init__(self) -> None:
        if self.action_mode not in ("plan", "control"):
            raise ValueError(f"action_mode must be 'plan' or 'control', got {self.action_mode!r}")
        if self.mode not in ("train", "eval"):
            raise ValueError(f"mode must be 'train' or 'eval', got {self.mode!r}")
        if self.mode == "train" and not self.towns:
            raise ValueError("training needs at least one town in EnvConfig.towns")
        if self.mode == "eval" and not self.suite:
            raise ValueError("evaluation needs a route suite: set EnvConfig.suite")
        for name in ("vehicles", "pedestrians"):
            low, high = getattr(self, name)
            if not 0 <= low < high:
                raise ValueError(f"EnvConfig.{name} must be a range [low, high) with 0 <= low < high, got "
                                 f"{(low, high)}")
        if self.max_episode_steps < 0 or self.route_index < 0:
            raise ValueError("max_episode_steps and route_index must not be negative")
        if self.episodes_per_town < 1:
            raise ValueError(f"episodes_per_town must be at least 1, got {self.episodes_per_town}")
        if self.town_steps < 1:
            raise ValueError(f"town_steps must be at least 1, got {self.town_steps}")
        if not math.isclose(self.world.step_length, 0.1):
            raise ValueError("the BEV history and the planner assume 10 Hz: world.step_length must be 0.1 s")
