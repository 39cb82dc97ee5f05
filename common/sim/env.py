"""PlanRLEnv: the gymnasium driving environment PPO trains on and the evaluator scores.

## Description
An ego car drives a route through a SUMO town with vehicles, pedestrians, traffic lights and stop
signs (``common.sim.sumo.world``), seen as Roach's bird's-eye view; the rules judge it on the env's side
(``common.sim.referee``). The policy either plans (the PlanRL
paper: a longitudinal acceleration and a lateral offset become a 1 s Frenet trajectory, checked for
kinematic feasibility and tracked by PID) or drives directly (Roach's [acceleration, steer]).

## Action space
``Box(low, high, (2,), float32)`` in physical units, by ``EnvConfig.action_mode``:

| mode      | action[0]                                   | action[1]                                      |
|-----------|---------------------------------------------|------------------------------------------------|
| "plan"    | a_lon: longitudinal accel, [-3.2, 3.5] m/s² | a_lat: lateral offset from route, [-3.5, 3.5] m |
| "control" | accel in [-1, 1]: >= 0 throttle, < 0 brake  | steer in [-1, 1]                               |

Lateral quantities are positive to the left.

Physical units on purpose: the paper's Beta heads are scaled from [0, 1] onto these ranges, its priors
and feasibility check are in m/s² and m, and checkpoints, the scripted expert and data sets use them. For
a symmetric normalised Box (Stable-Baselines3 warns without one) wrap the env:
``gymnasium.wrappers.RescaleAction(env, np.float32(-1), np.float32(1))`` (float32, or gymnasium warns).

``feasibility_check=False`` plans straight to (a_lat, 0, 0) ("Ours w/o KF"); ``rule_brake=True`` replaces
action[0] by its lower bound when a vehicle or pedestrian is in a short corridor ahead ("+ Rule",
``common.sim.rule_brake``). All modes see the same observation.

## Observation space
``Dict(bev=Box(0, 255, (15, 192, 192), uint8), measurements=Box((6,), float32))``. The BEV is 5 px/m,
the ego 40 px above the bottom edge, heading up (``common.sim.bev``); ``bev={"size_px": 96}`` draws the
same 38.4 m field on 96 px at 2.5 px/m (the compact preset's):

| channel | content                                                     | values                       |
|---------|-------------------------------------------------------------|------------------------------|
| 1       | drivable area                                               | 255                          |
| 2       | route, a 3.2 m wide line through the next 80 m              | 255                          |
| 3       | lane boundaries                                             | solid 255, dashed 120        |
| 4-7     | vehicles at t = -1.5, -1.0, -0.5, 0 s                       | 255                          |
| 8-11    | pedestrians at the same times, boxes twice their size       | 255                          |
| 12-15   | stop lines of lights and stop signs at the same times       | green 80, yellow 170, red 255; owed stop 255 |

``measurements`` = [steer, throttle, brake, gear, v_lon (m/s), v_lat (m/s, left +)], the controls as
applied by the vehicle after actuator lag.

## Rewards
R = R_spd + R_pos + R_rot + R_act + R_term (paper eqs. 1-6, ``common.sim.reward``): 1 - |v - v*|/6 with
the desired speed v* lowered ahead of vehicles, pedestrians, red/yellow lights and owed stop signs;
-0.5 |lateral distance to the route|; -|heading error|; -0.1 when the steer command changes by more than
0.01; on the step that ends an episode -1 - v for a collision, red light or stop sign, -1 for a route
deviation or blockage.

## Starting state
Training (``mode="train"``): a town drawn from ``towns``, vehicle and pedestrian counts drawn uniformly
from ``vehicles`` and ``pedestrians``, a random long route extended as it runs out (Roach's endless
task); the ego stands at the route's start. ``reset(options={"town": name})`` fixes the town for one
episode. Evaluation (``mode="eval"``): the town, route, traffic and seed of one route-suite entry
(``suite`` and ``route_index``, or ``reset(options={"route_index": i})``); the reset seed does not change it,
``options={"repetition": k}`` drives the route with the traffic seed of repetition k.

## Episode end
Training: *terminated* on the first collision (vehicle, off-road, or pedestrian, its box grown as the BEV
draws it: ``RulesConfig.pedestrian_box_scale``), red light run, stop sign run, route deviation (> 3.5 m) or
blockage (< 0.1 m/s for 90 s, or for 10 s in all while nothing asks the ego to wait:
``RulesConfig.idle_time``). Never truncated (no time limit) unless
``EnvConfig.max_episode_steps`` is set. Evaluation, as the leaderboard: *terminated* on route completion,
blockage or route deviation (> 30 m); *truncated* on the route timeout or ``EnvConfig.max_episode_steps``;
collisions and red lights are counted, not ended on.

Time limits are the env's, decided in one place (``common.sim.env_info.episode_end``): the route timeout
(a referee event) and ``EnvConfig.max_episode_steps``, the one step limit the project sets (for one ego,
for a town of egos, where gymnasium's make_vec hands it to the vector env, and in evaluation, whose last
step carries ``info["route_record"]`` ended by "step_limit"). ``gymnasium.make(..., max_episode_steps=N)``
is gymnasium's own ``TimeLimit`` wrapper, which truncates from outside the env, so that step carries no
record; ``env.unwrapped.route_record`` is the record so far either way, and
``gymnasium.make(..., config=EnvConfig(max_episode_steps=N))`` sets the env's own.

## Arguments
``gymnasium.make("PlanRL/Town-v0", config=EnvConfig(...), render_mode="rgb_array")`` (after
``import common.sim``, which registers it), any EnvConfig field as a keyword (``action_mode="control"``,
``bev={"size_px": 96}`` for the compact preset's picture), or ``PlanRLEnv(config, render_mode)``. A process
that has not imported the project names the module too, ``"common.sim:PlanRL/Town-v0"``
(``common.env_id.QUALIFIED_ENV_ID``; gymnasium 1.x has no entry-point plugins). One simulation per process:
run parallel copies as separate processes (``AsyncVectorEnv(..., context="spawn")``, ``SubprocVecEnv``).
Render modes: ``"rgb_array"`` only; ``render_mode="human"`` works through gymnasium's ``HumanRendering``
wrapper, which ``gymnasium.make`` applies with a warning and which needs pygame (not a dependency here).
For training, ``gymnasium.make_vec("PlanRL/Town-v0", num_envs=K, vectorization_mode="vector_entry_point")``
drives K egos in one shared town, re-placing an ego whose episode ends while the town goes on
(``common.sim.multi_env``, same-step autoreset); ``EnvConfig.episodes_per_town`` and ``town_steps`` say
when SUMO restarts.

## Info
| key             | content                                                                          |
|-----------------|----------------------------------------------------------------------------------|
| event           | the TerminalEvent name that ended the episode on this step, or None               |
| reward_terms    | dict: speed, position, rotation, action, terminal, desired_speed, total           |
| infractions     | dict of counts so far this episode (see ``INFRACTION_KEYS``)                      |
| trajectory      | (N, 4) float32 planned [x, y, yaw, v], world frame; after reset the ego's pose    |
|                 | repeated (one shape on every step, for vector envs); (0, 4) in control mode       |
| control         | (3,) float32 [throttle, steer, brake] sent to the world                          |
| rule_brake      | whether the emergency-brake rule overrode action[0] this step                    |
| route_completion| fraction of the route driven; distance_along and distance_driven in metres too   |
| town, route_id  | the town's name; the suite entry's id in evaluation ("" in training)             |
| route_record    | evaluation only, on the step that ends the route: the leaderboard record          |
|                 | (a common.sim.metrics.RouteRecord: scores, ending, infractions with where, return) |

## Version history
- v0: first version.
"""

from __future__ import annotations

import collections
import dataclasses
import time
from typing import TYPE_CHECKING, Any

import gymnasium
import numpy as np
from gymnasium import spaces

from common.config import from_dict, to_dict
from common.control import TrajectoryTracker
from common.planning import ReferencePath, Trajectory, plan_trajectory
from common.sim.backend import EgoView, WorldBackend
from common.sim.bev import BevMap, render_bev, route_ahead, world_to_pixels
from common.sim.env_config import EnvConfig
from common.sim.env_info import INFRACTION_KEYS, count_infractions, episode_end, planned_points, step_info
from common.sim.env_start import env_suite, env_world, start_training, suite_entry
from common.sim.metrics import RouteRecord, RouteRecorder, town_label
from common.sim.referee import Refereed
from common.sim.reward import RewardTerms, compute_reward
from common.sim.rule_brake import brake_action, emergency_brake_needed
from common.sim.state import Route, Snapshot, TerminalEvent
from common.vehicle import VehicleControl, VehicleGeometry

__all__ = ["INFRACTION_KEYS", "EnvConfig", "PlanRLEnv"]

if TYPE_CHECKING:
    from common.sim.suites import Suite

_CONTROL_BOUNDS = (np.array([-1.0, -1.0], np.float32), np.array([1.0, 1.0], np.float32))
_MEASUREMENT_LOW = np.array([-1.0, 0.0, 0.0, 0.0, -100.0, -100.0], np.float32)
_MEASUREMENT_HIGH = np.array([1.0, 1.0, 1.0, 5.0, 100.0, 100.0], np.float32)


class PlanRLEnv(gymnasium.Env):
    """The PlanRL driving environment; the module docstring is its documentation."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None, *,
                 backend: WorldBackend | None = None, **settings: Any) -> None:
        """``settings`` override fields of ``config`` (nested ones as dicts), as ``gymnasium.make`` passes them:
        ``gymnasium.make("PlanRL/Town-v0", action_mode="control", towns=["grid_small"])``. ``backend``: the
        simulator to drive (``common.sim.backend``); None builds SUMO's from ``config.world`` (``world`` is
        that setting, as a keyword too: ``world={"cache_dir": ...}``). Either way the referee judges what it
        reports (``common.sim.referee``).
        """
        config = config or EnvConfig()
        if settings:
            config = from_dict(EnvConfig, {**to_dict(config), **settings})
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got "
                             f"{render_mode!r} (a window: gymnasium.make(..., render_mode='human'), which "
                             f"wraps rgb_array frames in gymnasium's HumanRendering and needs pygame)")
        self.config = config
        self.render_mode = render_mode
        self.render_scale = 2
        """Picture pixels per BEV pixel in ``render()``."""
        size = config.bev.size_px
        self.observation_space = spaces.Dict({
            "bev": spaces.Box(0, 255, (15, size, size), np.uint8),
            "measurements": spaces.Box(_MEASUREMENT_LOW, _MEASUREMENT_HIGH, (6,), np.float32),
        })
        if config.action_mode == "plan":
            (lon_low, lon_high), (lat_low, lat_high) = (config.planner.accel_lon_range,
                                                        config.planner.lateral_offset_range)
            low, high = np.array([lon_low, lat_low], np.float32), np.array([lon_high, lat_high], np.float32)
        else:
            low, high = _CONTROL_BOUNDS
        self.action_space = spaces.Box(low, high, (2,), np.float32)

        world_config = config.world
        self.world: Refereed | EgoView = env_world(config, backend)
        """The world, judged by the referee (``common.sim.referee``); one ego of a shared town (``sharing``)."""
        self.planner_config = dataclasses.replace(config.planner, feasibility=config.feasibility_check)
        self.tracker = TrajectoryTracker(config.pid, world_config.ego.geometry, world_config.step_length)
        self._bev_maps: dict[str, BevMap] = {}
        self._history: collections.deque[Snapshot] = collections.deque(maxlen=config.bev.history_length)
        self._route: Route | None = None
        self._route_arc = np.zeros(0)
        self._reference: ReferencePath | None = None
        self._s_hint: float | None = None
        self._trajectory: Trajectory | None = None
        self._bev: np.ndarray | None = None
        self._previous_steer = 0.0
        self._infractions: dict[str, int] = {}
        self._steps = 0
        self._town = ""
        self._route_id = ""
        self._suite: Suite | None = None
        self._recorder: RouteRecorder | None = None
        self.timings: dict[str, float] = dict.fromkeys(("world", "raster", "planner", "controller", "reward"),
                                                       0.0)
        """Seconds spent per phase since construction; the benchmark reads them."""

    @classmethod
    def sharing(cls, config: EnvConfig, ego: EgoView, bev_maps: dict[str, BevMap]) -> PlanRLEnv:
        """An env for one ego of a town that a vector env steps (``common.sim.multi_env``): ``ego`` is that
        ego of the shared World (``World.ego``), ``bev_maps`` the town rasters all its egos share. Only
        ``begin_episode``, ``act`` and ``finish_step`` are used; the vector env moves the world and judges
        its snapshots."""
        env = cls(config, backend=ego)
        env.world, env._bev_maps = ego, bev_maps
        return env

    # --- gymnasium API -------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        rng = self.np_random
        started = time.perf_counter()
        if self.config.mode == "train":
            self._town, snapshot = start_training(self.config, rng, options.get("town"), self.world.reset)
        else:
            self._suite = self._suite or env_suite(self.config)
            index = int(options.get("route_index", self.config.route_index))
            repetition = int(options.get("repetition", 0))  # another traffic seed
            entry = suite_entry(self._suite, index, repetition)
            self._town = str(entry.town)
            self._route_id = entry.route_id
            snapshot = self.world.reset(entry.town, entry.seed, entry.vehicles, entry.pedestrians, entry.waypoints)
            self._recorder = RouteRecorder(entry.route_id, self._town, self.world.route.length, index, repetition)
        self.timings["world"] += time.perf_counter() - started
        return self.begin_episode(snapshot, self._town)

    def begin_episode(self, snapshot: Snapshot, town: str) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """The first observation and info of an episode the world just placed the ego for, in ``town``: what
        ``reset`` does once the world is reset, and what a town shared by several egos does for each
        (``common.sim.multi_env``)."""
        self._town = town
        if self._town not in self._bev_maps:
            self._bev_maps[self._town] = BevMap(self.world.road_map, self.config.bev)
        self.tracker.reset()
        self._history.clear()
        self._history.append(snapshot)
        self._route = None
        self._trajectory = None
        self._previous_steer = 0.0
        self._infractions = dict.fromkeys(INFRACTION_KEYS, 0)
        self._steps = 0
        observation = self._observe(snapshot)
        return observation, self._info(snapshot, None, None, VehicleControl(), False)

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        control, fired = self.act(action)
        started = time.perf_counter()
        snapshot = self.world.step(control)
        self.timings["world"] += time.perf_counter() - started
        return self.finish_step(snapshot, control, fired)

    def act(self, action: np.ndarray) -> tuple[VehicleControl, bool]:
        """The first half of ``step``, before the world moves: the action checked, the emergency-brake rule,
        and the control it becomes (planner and PID in plan mode); whether the rule fired."""
        if not self._history:
            raise RuntimeError("PlanRLEnv.step() called before reset()")
        action = np.asarray(action, dtype=np.float32)
        low, high = self.action_space.low, self.action_space.high
        slack = 1e-3 * (high - low)  # float rounding of a rescaled Beta sample, nothing more
        if action.shape != (2,) or not np.isfinite(action).all() or (action < low - slack).any() \
                or (action > high + slack).any():
            raise ValueError(f"action must be 2 finite numbers within {low} .. {high}, got {action!r}")
        action = np.clip(action, low, high)
        snapshot = self._history[-1]
        fired = self.config.rule_brake and emergency_brake_needed(snapshot, self.ego_geometry, self.config.rule,
                                                                  self._route, self._route_arc)
        if fired:
            action = brake_action(action, self.action_space.low)

        return self._control(snapshot, action), fired

    def finish_step(self, snapshot: Snapshot, control: VehicleControl, fired: bool
                    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """The second half of ``step``, once the world moved with ``control``: ``step``'s return values."""
        self._history.append(snapshot)
        self._steps += 1
        count_infractions(self._infractions, snapshot.events)
        terminated, truncated, event = episode_end(snapshot.events, self.config.mode, self._steps,
                                                   self.config.max_episode_steps)
        started = time.perf_counter()
        terms = compute_reward(snapshot, control.steer, self._previous_steer, event, self.config.reward)
        self.timings["reward"] += time.perf_counter() - started
        if self._recorder is not None:
            self._recorder.add(snapshot, float(terms.total))
        self._previous_steer = control.steer
        observation = self._observe(snapshot)
        info = self._info(snapshot, event, terms, control, fired)
        if self._recorder is not None and (terminated or truncated):
            if truncated:
                self._recorder.cut()  # a no-op where the route timeout ended it
            info["route_record"] = self._recorder.record()
        return observation, float(terms.total), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None or self._bev is None:
            return None
        from common.sim.render import render_rgb  # pictures only when asked for

        ego = self._history[-1].ego
        pixels = None
        if self._trajectory is not None:
            points = np.stack([self._trajectory.x, self._trajectory.y], axis=1)
            pixels = world_to_pixels(points, ego.x, ego.y, ego.yaw, self.config.bev)
        captions = (town_label(self._town), f"t {self._history[-1].time:5.1f} s  v {ego.speed:4.1f} m/s")
        return render_rgb(self._bev, self.config.bev, self.ego_geometry, pixels, self.render_scale,
                          captions)

    def close(self) -> None:
        self.world.close()

    # --- the latest world state, for wrappers and scripted drivers ------------------------------

    @property
    def snapshot(self) -> Snapshot | None:
        """The newest world snapshot (None before the first reset)."""
        return self._history[-1] if self._history else None

    @property
    def ego_geometry(self) -> VehicleGeometry:
        """The ego's box and wheelbase, as the world simulates it."""
        return self.config.world.ego.geometry

    @property
    def route(self) -> Route | None:
        """The route being driven (replaced by a longer one when an endless route is extended)."""
        return self.world.route

    @property
    def trajectory(self) -> Trajectory | None:
        """The trajectory planned on the last step (plan mode), else None."""
        return self._trajectory

    @property
    def route_record(self) -> RouteRecord | None:
        """Evaluation: the leaderboard record of the route so far, as ``info["route_record"]`` gives it on the
        step the env ends the route; for an episode a wrapper cut short (gymnasium's TimeLimit). None in
        training and before the first reset."""
        return self._recorder.record() if self._recorder is not None else None

    # --- one step, phase by phase ---------------------------------------------------------------

    def _control(self, snapshot: Snapshot, action: np.ndarray) -> VehicleControl:
        if self.config.action_mode == "control":
            accel, steer = float(action[0]), float(action[1])
            return VehicleControl(throttle=max(accel, 0.0), steer=steer, brake=max(-accel, 0.0))
        started = time.perf_counter()
        self._refresh_route()
        self._trajectory = plan_trajectory(self._reference, snapshot.ego, float(action[0]), float(action[1]),
                                           self.planner_config, self._s_hint)
        self._s_hint = float(self._trajectory.s[0])
        planned = time.perf_counter()
        control = self.tracker.control(snapshot.ego, self._trajectory)
        self.timings["planner"] += planned - started
        self.timings["controller"] += time.perf_counter() - planned
        return control

    def _refresh_route(self) -> None:
        """Rebuild what depends on the route when the world replaced it (an endless route grew)."""
        route = self.world.route
        if route is self._route:
            return
        self._route = route
        self._route_arc = route.arc_length
        if self.config.action_mode == "plan":
            self._reference = ReferencePath.from_points(route.points)
            self._s_hint = None

    def _observe(self, snapshot: Snapshot) -> dict[str, np.ndarray]:
        started = time.perf_counter()
        self._refresh_route()
        line = route_ahead(self._route.points, self._route_arc, snapshot.progress.distance_along,
                           self.config.bev.route_ahead_m)
        self._bev = render_bev(self._bev_maps[self._town], self._history, line)
        self.timings["raster"] += time.perf_counter() - started
        ego = snapshot.ego
        measurements = np.array([ego.steer, ego.throttle, ego.brake, ego.gear, ego.speed, ego.lateral_speed],
                                np.float32)
        np.clip(measurements, _MEASUREMENT_LOW, _MEASUREMENT_HIGH, out=measurements)
        return {"bev": self._bev, "measurements": measurements}

    def _info(self, snapshot: Snapshot, event: TerminalEvent | None, terms: RewardTerms | None,
              control: VehicleControl, fired: bool) -> dict[str, Any]:
        planned = planned_points(self._trajectory, snapshot.ego, self.config.action_mode,
                                 len(self.planner_config.sample_times))
        return step_info(snapshot, event, terms, control, fired, self._infractions, planned,
                         self.world.distance_driven, self._town, self._route_id)
