"""PlanRLEnv's episode logic on the in-memory world (tests/sim/fake_world.py): how events end training and
evaluation episodes, the step limit, the emergency-brake rule, infraction counts and the route record,
the referee judging what the fake world reports (a red light run, leaving the road), and a town of egos
on it. The world is staged, so these need no SUMO; test_env.py drives the same env through a real town."""

from __future__ import annotations

import numpy as np
import pytest

from common.sim.env import INFRACTION_KEYS, EnvConfig, PlanRLEnv
from common.sim.state import StepEvents
from common.sim.suites import load_suite, repetition_seed
from tests.sim.fake_world import FakeWorld, drive

TRAIN = dict(towns=("grid_small",), vehicles=(0, 1), pedestrians=(0, 1), action_mode="control")
EVAL = dict(mode="eval", suite="procedural_smoke", action_mode="control")
GO = (0.5, 0.0)
"""Half throttle, straight on (control mode)."""


def make(world: FakeWorld, **fields) -> PlanRLEnv:
    env = PlanRLEnv(EnvConfig(**{**TRAIN, **fields}), backend=world)
    env.reset(seed=0)
    return env


@pytest.mark.parametrize(("events", "train", "evaluation"), [
    (StepEvents(red_light=True), (True, False, "red_light"), (False, False, None)),
    (StepEvents(stop_sign=True), (True, False, "stop_sign"), (False, False, None)),
    (StepEvents(collision_pedestrian=("p1",)), (True, False, "collision"), (False, False, None)),
    (StepEvents(collision_static=True), (True, False, "collision"), (False, False, None)),
    (StepEvents(route_deviation=True), (True, False, "route_deviation"), (True, False, "route_deviation")),
    (StepEvents(blocked=True), (True, False, "blocked"), (True, False, "blocked")),
    (StepEvents(route_completed=True), (False, False, None), (True, False, None)),
    (StepEvents(timeout=True), (False, False, None), (False, True, None)),
    (StepEvents(), (False, False, None), (False, False, None)),
])
def test_an_event_ends_training_and_evaluation_by_their_own_rules(events, train, evaluation):
    for fields, expected in ((TRAIN, train), (EVAL, evaluation)):
        env = make(FakeWorld({3: events}), **fields)
        steps = drive(env, GO, 3)
        assert [step[1] or step[2] for step in steps[:2]] == [False, False]  # quiet steps go on
        _, terminated, truncated, info = steps[-1]
        assert (terminated, truncated, info["event"]) == expected, fields["action_mode"] + str(fields.get("mode"))


def test_a_terminal_event_costs_one_plus_speed_in_the_reward():
    env = make(FakeWorld({20: StepEvents(red_light=True)}))
    reward, terminated, _, info = drive(env, GO, 20)[-1]
    speed = env.snapshot.ego.speed
    assert terminated and speed > 0.5
    assert info["reward_terms"]["terminal"] == pytest.approx(-1.0 - speed)
    assert reward == pytest.approx(info["reward_terms"]["total"])


@pytest.mark.parametrize("fields", [TRAIN, EVAL], ids=["train", "eval"])
def test_max_episode_steps_truncates_on_its_step(fields):
    env = make(FakeWorld(), max_episode_steps=4, **fields)
    ends = [(terminated, truncated) for _, terminated, truncated, _ in drive(env, GO, 4)]
    assert ends == [(False, False)] * 3 + [(False, True)]
    env.reset(seed=0)  # the count starts again
    assert not drive(env, GO, 3)[-1][2]


def test_without_a_step_limit_training_never_truncates():
    env = make(FakeWorld())
    assert not any(terminated or truncated for _, terminated, truncated, _ in drive(env, GO, 300))


def test_the_rule_brake_overrides_the_throttle_only_while_a_car_is_close_ahead():
    world = FakeWorld(vehicle_ahead=12.0)
    env = make(world, rule_brake=True)
    fired, throttles = [], []
    for _, _, _, info in drive(env, (1.0, 0.0), 40):
        fired.append(info["rule_brake"])
        throttles.append(float(info["control"][0]))
    first = fired.index(True)
    assert not any(fired[:first]) and first > 0  # the corridor reaches the car once the ego is near or fast
    assert throttles[first] == 0.0 and throttles[first - 1] == 1.0
    # braking shrinks the corridor until it lets go, so the ego creeps up but never reaches the car
    car_rear = float(env.route.points[0, 0]) + 12.0 - 4.5 / 2
    assert env.snapshot.ego.x + env.ego_geometry.length / 2 < car_rear
    assert sum(fired) > 10
    assert env.ego_geometry == EnvConfig().world.ego.geometry  # what the corridor and the scripted drivers use
    plain = make(FakeWorld(vehicle_ahead=12.0), rule_brake=False)
    assert not any(info["rule_brake"] for *_, info in drive(plain, (1.0, 0.0), 40))


def test_infractions_count_each_agent_and_each_event_until_the_next_reset():
    events = {2: StepEvents(collision_vehicle=("a", "b")), 4: StepEvents(collision_vehicle=("a",), red_light=True),
              6: StepEvents(stop_sign=True)}
    env = make(FakeWorld(events), **EVAL)
    info = drive(env, GO, 6)[-1][-1]
    assert set(info["infractions"]) == set(INFRACTION_KEYS)
    assert info["infractions"] == {**dict.fromkeys(INFRACTION_KEYS, 0), "collision_vehicle": 3, "red_light": 1,
                                   "stop_sign": 1}
    _, info = env.reset(seed=0)
    assert not any(info["infractions"].values())


def test_evaluation_gives_the_route_record_on_the_step_that_ends_the_route_only():
    events = {3: StepEvents(red_light=True), 8: StepEvents(route_completed=True)}
    env = make(FakeWorld(events), **EVAL)
    steps = drive(env, GO, 8)
    assert all("route_record" not in info for *_, info in steps[:-1])
    _, terminated, _, info = steps[-1]
    record = info["route_record"]
    assert terminated and record == env.route_record
    assert record.ended_by == "completed" and record.red_lights == 1 and record.route_completion == 100.0
    assert record.route_id == info["route_id"] != "" and record.steps == 8
    assert record.episode_return == pytest.approx(sum(reward for reward, *_ in steps))
    assert [infraction.kind for infraction in record.infractions] == ["red_lights"]


def test_a_truncated_evaluation_carries_its_record_and_training_none():
    env = make(FakeWorld(), max_episode_steps=5, **EVAL)
    info = drive(env, GO, 5)[-1][-1]
    record = info["route_record"]
    assert record.ended_by == "step_limit" and 0 < record.route_completion < 100 and record == env.route_record
    training = make(FakeWorld(), max_episode_steps=5)
    assert "route_record" not in drive(training, GO, 5)[-1][-1] and training.route_record is None


def test_evaluation_resets_the_world_with_the_suite_entry_and_repetition_seed():
    world = FakeWorld()
    env = make(world, **EVAL)
    env.reset(options={"route_index": 1, "repetition": 2})
    (_, seed0, *_), (town, seed1, vehicles, pedestrians, routes) = world.resets
    entry = load_suite("procedural_smoke").entries[1]
    assert (town, seed1, vehicles, pedestrians) == (entry.town, repetition_seed(entry.seed, 2), entry.vehicles,
                                                    entry.pedestrians)
    assert routes[0].shape[1] == 2  # the suite's waypoints go to the world
    with pytest.raises(ValueError, match="route_index 9"):
        env.reset(options={"route_index": 9})


def test_training_draws_the_town_and_seed_from_the_reset_seed():
    first, second = FakeWorld(), FakeWorld()
    make(first, towns=("grid_small", "curvy_grid"))
    make(second, towns=("grid_small", "curvy_grid"))
    assert first.resets == second.resets
    env = make(first, towns=("grid_small", "curvy_grid"))
    env.reset(seed=0, options={"town": "curvy_grid"})
    assert first.resets[-1][0] == "curvy_grid"
    env.close()
    assert first.closed == 1


def test_sumo_and_the_fake_world_both_offer_every_member_of_the_seam():
    from common.sim.backend import EgoView, WorldBackend, sumo_world
    from common.sim.referee import Refereed
    from common.sim.rules import RulesConfig
    from common.sim.sumo.world_config import WorldConfig

    members = {name for name in dir(WorldBackend) if not name.startswith("_")}
    assert {"reset", "reset_egos", "step", "step_egos", "replace_ego", "ego", "close", "road_map", "route",
            "distance_driven"} <= members
    ego_members = {name for name in dir(EgoView) if not name.startswith("_")}
    sumo = sumo_world(WorldConfig())  # builds no town until reset
    judged = Refereed(FakeWorld(), RulesConfig(), WorldConfig().ego.geometry, 0.1)
    for world in (sumo, FakeWorld(), judged):
        assert [name for name in sorted(members) if not hasattr(world, name)] == [], type(world).__name__
        assert [name for name in sorted(ego_members) if not hasattr(world.ego(1), name)] == [], type(world).__name__


# --- the referee: the fake world reports state only, the env's rules judge it ----------------------------


def test_the_referee_judges_a_red_light_run_on_the_fake_world():
    env = make(FakeWorld(red_light_ahead=20.0))
    assert env.snapshot.events == StepEvents()  # the world reports no event itself
    terminated, steps = False, 0
    while not terminated and steps < 80:
        _, _, terminated, _, info = env.step(np.float32(GO))
        steps += 1
    assert terminated and info["event"] == "red_light" and info["infractions"]["red_light"] == 1
    # the rear point crossed the line: 0.8 half-lengths behind the centre, so the centre is beyond it
    line = float(env.route.points[0, 0]) + 20.0
    assert line < env.snapshot.ego.x < line + env.ego_geometry.length
    assert info["reward_terms"]["terminal"] == pytest.approx(-1.0 - env.snapshot.ego.speed)
    evaluation = make(FakeWorld(red_light_ahead=20.0), **EVAL)
    steps = drive(evaluation, GO, 80)
    assert not any(terminated or truncated for _, terminated, truncated, _ in steps)  # counted, not ended on
    assert steps[-1][3]["infractions"]["red_light"] == 1 and evaluation.route_record.red_lights == 1


def test_the_referee_judges_leaving_the_road_on_the_fake_world():
    veer = (0.5, 0.05)  # a slight left steer: over the left lane and off the road's edge at y = 3.5
    env = make(FakeWorld(), **EVAL)
    steps = drive(env, veer, 60)
    assert env.snapshot.ego.y > 3.5 + env.ego_geometry.width
    assert [info["infractions"]["collision_static"] for *_, info in steps][::20] == [0, 0, 0]
    assert steps[-1][3]["infractions"]["collision_static"] == 1  # once, while it stays off the road
    assert env.route_record.collisions_static == 1 and not any(step[1] or step[2] for step in steps)
    training = make(FakeWorld())
    ended = [info["event"] for _, terminated, _, info in drive(training, veer, 60) if terminated]
    assert ended[0] == "route_deviation"  # training's 3.5 m from the route comes first, then the kerb
    assert "collision" in ended and training.snapshot.events == StepEvents()  # off the road for good


def test_the_referee_adds_its_events_to_those_the_world_reports_counting_each_once():
    env = make(FakeWorld({1: StepEvents(collision_static=True)}), **EVAL)
    info = drive(env, (0.5, 0.05), 60)[-1][3]
    # the world's own off-road report on step 1 and the referee's when the ego leaves the road later
    assert info["infractions"]["collision_static"] == 2


def test_a_town_of_egos_on_the_fake_world_judges_each_ego_and_replaces_the_one_that_ended():
    from common.sim.multi_env import TownVectorEnv

    world = FakeWorld(red_light_ahead=20.0)
    envs = TownVectorEnv(2, EnvConfig(**TRAIN), backend=world)  # ego 1 starts 30 m on, past the light
    try:
        envs.reset(seed=0)
        ended = None
        for step in range(80):
            _, _, terminated, truncated, infos = envs.step(np.tile(np.float32(GO), (2, 1)))
            if terminated.any() or truncated.any():
                ended = step, terminated.copy(), infos
                break
        step, terminated, infos = ended
        assert terminated.tolist() == [True, False] and infos["final_info"]["event"][0] == "red_light"
        assert envs.egos[0].snapshot.ego.x == float(world.ego(0).route.points[0, 0])  # re-placed at the start
        assert envs.egos[1].snapshot.ego.x > envs.egos[0].snapshot.ego.x + 30.0  # the other drives on
    finally:
        envs.close()
    assert world.closed == 1
