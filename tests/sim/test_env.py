"""PlanRLEnv end to end on a real SUMO town: API checks, the action modes, terminations, info. The episode
logic alone (which event ends what, step limits, counts, the route record) is in test_env_logic.py."""

from __future__ import annotations

import dataclasses

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env, env_render_passive_checker

import common.sim  # noqa: F401  (registers PlanRL/Town-v0)
from common.sim.env import INFRACTION_KEYS, EnvConfig, PlanRLEnv
from common.sim.rule_brake import RuleBrakeConfig
from common.sim.rules import RulesConfig
from common.sim.scripted import ScriptedDriver
from common.sim.sumo.world import WorldConfig

TOWN = "grid_small"
EMPTY = dict(towns=(TOWN,), vehicles=(0, 1), pedestrians=(0, 1))
SEED = 0  # a route whose first 150 m have a corner and a stop sign but no light


def with_rules(**rules) -> WorldConfig:
    return dataclasses.replace(WorldConfig(), rules=dataclasses.replace(RulesConfig(), **rules))


@pytest.fixture
def make_env():
    envs = []

    def make(render_mode=None, **fields):
        env = PlanRLEnv(EnvConfig(**{**EMPTY, **fields}), render_mode=render_mode)
        envs.append(env)
        return env

    yield make
    for env in envs:
        env.close()


@pytest.mark.filterwarnings("ignore:.*we recommend using a symmetric and normalized space")
@pytest.mark.parametrize("action_mode", ["plan", "control"])
def test_passes_the_gymnasium_env_checker(action_mode):
    env = gymnasium.make("PlanRL/Town-v0", config=EnvConfig(action_mode=action_mode, towns=(TOWN,),
                                                            vehicles=(5, 6), pedestrians=(5, 6)),
                         render_mode="rgb_array")
    try:
        assert isinstance(env.unwrapped, PlanRLEnv)
        # the render check would reset a second env while this one runs: one SUMO per process
        check_env(env.unwrapped, skip_render_check=True, skip_close_check=True)
        env_render_passive_checker(env.unwrapped)
    finally:
        env.close()


def test_spaces_follow_the_contract(make_env):
    plan, control = make_env(), make_env(action_mode="control")
    np.testing.assert_allclose(plan.action_space.low, [-3.2, -3.5])
    np.testing.assert_allclose(plan.action_space.high, [3.5, 3.5])
    np.testing.assert_allclose(control.action_space.low, [-1, -1])
    assert plan.observation_space["bev"].shape == (15, 192, 192)
    assert plan.observation_space["measurements"].shape == (6,)


def test_reset_observation_and_info(make_env):
    env = make_env()
    observation, info = env.reset(seed=SEED)
    assert env.observation_space.contains(observation)
    bev = observation["bev"]
    ego_row = 152
    assert bev[0, ego_row, 96] == 255 and bev[1, ego_row - 10, 96] == 255  # on the road, on the route
    assert info["event"] is None and info["town"] == TOWN
    assert set(info["infractions"]) == set(INFRACTION_KEYS) and not any(info["infractions"].values())
    np.testing.assert_array_equal(observation["measurements"][[0, 1, 2, 4, 5]], 0.0)


@pytest.mark.parametrize("fields", [dict(action_mode="plan"), dict(action_mode="plan", feasibility_check=False),
                                    dict(action_mode="control"), dict(action_mode="plan", rule_brake=True)],
                         ids=["plan", "plan-no-kf", "control", "plan-rule"])
def test_every_action_mode_drives_the_scripted_route(make_env, fields):
    env = make_env(**fields)
    env.reset(seed=SEED)
    driver = ScriptedDriver()
    rewards, lateral = [], []
    for _ in range(150):
        _, reward, terminated, truncated, info = env.step(driver.act(env.snapshot, env.route, env.config.action_mode))
        assert not (terminated or truncated), info["event"]
        rewards.append(reward)
        lateral.append(env.snapshot.progress.lateral_distance)
        assert reward == pytest.approx(info["reward_terms"]["total"])
    assert info["distance_along"] > 60.0
    assert max(lateral) < 0.8
    assert np.mean(rewards) > 0.6
    if env.config.action_mode == "plan":
        assert info["trajectory"].shape == (11, 4)
        # the plan starts at the ego and runs forward along its heading
        assert np.hypot(*(info["trajectory"][0, :2] - [env.snapshot.ego.x, env.snapshot.ego.y])) < 2.0
    else:
        assert info["trajectory"].shape == (0, 4)


def test_same_seed_and_actions_give_the_same_episode(make_env):
    env = make_env(vehicles=(10, 11), pedestrians=(10, 11))
    runs = []
    for _ in range(2):
        observation, _ = env.reset(seed=7)
        env.action_space.seed(7)
        for _ in range(20):
            observation, reward, *_ = env.step(env.action_space.sample())
        runs.append((observation, reward))
    np.testing.assert_array_equal(runs[0][0]["bev"], runs[1][0]["bev"])
    assert runs[0][1] == runs[1][1]


def test_blocked_ends_the_episode_with_minus_one(make_env):
    env = make_env(world=with_rules(blocked_time=2.0))
    env.reset(seed=SEED)
    for step in range(1, 40):
        _, reward, terminated, truncated, info = env.step(np.array([-3.2, 0.0], np.float32))
        if terminated:
            break
    assert info["event"] == "blocked" and step <= 22 and not truncated
    assert info["reward_terms"]["terminal"] == pytest.approx(-1.0)
    assert info["infractions"]["blocked"] == 1


def test_route_deviation_ends_the_episode(make_env):
    env = make_env(world=with_rules(route_deviation_distance=1.5))
    env.reset(seed=SEED)
    for _ in range(80):
        _, _, terminated, _, info = env.step(np.array([1.0, 3.5], np.float32))
        if terminated:
            break
    assert info["event"] == "route_deviation"
    assert info["reward_terms"]["terminal"] == pytest.approx(-1.0)


def test_leaving_the_road_is_a_collision_costing_one_plus_speed(make_env):
    env = make_env(action_mode="control")
    env.reset(seed=SEED)
    for _ in range(100):
        _, _, terminated, _, info = env.step(np.array([0.6, 1.0], np.float32))
        if terminated:
            break
    assert info["event"] == "collision" and info["infractions"]["collision_static"] == 1
    speed = np.hypot(env.snapshot.ego.speed, env.snapshot.ego.lateral_speed)
    assert info["reward_terms"]["terminal"] == pytest.approx(-1.0 - speed)


def test_the_rule_brake_brakes_whatever_the_policy_says(make_env):
    # a corridor 60 m long and 100 m wide ahead catches any vehicle in front
    env = make_env(vehicles=(40, 41), rule_brake=True, rule=RuleBrakeConfig(min_gap=60.0, lateral_margin=50.0))
    env.reset(seed=3)
    fired = []
    for _ in range(30):
        _, _, _, _, info = env.step(np.array([3.5, 0.0], np.float32))
        fired.append(info["rule_brake"])
        if info["rule_brake"]:
            assert info["control"][0] == 0.0  # no throttle while the rule holds
    assert any(fired)
    assert env.unwrapped.snapshot.ego.speed < 1.0


def test_render_draws_the_planned_trajectory(make_env):
    env = make_env(render_mode="rgb_array")
    env.reset(seed=SEED)
    env.step(np.array([1.0, 0.0], np.float32))
    image = env.render()
    assert image.shape[1:] == (384, 3) and image.shape[0] > 384  # the picture below its caption band
    assert (np.all(image == [0, 230, 0], axis=-1)).sum() > 20


def test_config_rejects_nonsense():
    with pytest.raises(ValueError, match="action_mode"):
        EnvConfig(action_mode="teleport")
    with pytest.raises(ValueError, match="vehicles"):
        EnvConfig(vehicles=(5, 5))
    with pytest.raises(ValueError, match="suite"):
        EnvConfig(mode="eval")


def test_evaluation_drives_a_suite_route_to_completion(make_env):
    env = make_env(mode="eval", suite="procedural_smoke", route_index=0)
    _, info = env.reset(seed=123)
    assert info["route_id"] == "smoke_0"
    driver = ScriptedDriver()
    for _ in range(600):
        _, _, terminated, truncated, info = env.step(driver.act(env.snapshot, env.route, "plan"))
        if terminated or truncated:
            break
    assert terminated and not truncated and info["event"] is None
    assert info["route_completion"] > 0.99
    _, info = env.reset(options={"route_index": 2})
    assert info["route_id"] == "smoke_2"


def _make_registered(config: EnvConfig):
    return gymnasium.make("PlanRL/Town-v0", config=config)


@pytest.mark.slow
def test_parallel_copies_run_as_separate_processes():
    import functools

    config = EnvConfig(**{**EMPTY, "vehicles": (5, 10)}, max_episode_steps=4)
    envs = gymnasium.vector.AsyncVectorEnv([functools.partial(_make_registered, config)] * 2, context="spawn")
    try:
        observations, infos = envs.reset(seed=[1, 2])
        assert observations["bev"].shape == (2, 15, 192, 192)
        ended = 0
        for _ in range(10):  # episodes of 4 steps: the autoreset steps mix reset and step infos
            observations, rewards, terminated, truncated, infos = envs.step(envs.action_space.sample())
            ended += int(truncated.sum())
        assert ended >= 2 and infos["trajectory"].shape == (2, 11, 4)
    finally:
        envs.close()


def test_make_takes_config_fields_as_keywords_and_rejects_bad_actions():
    env = gymnasium.make("PlanRL/Town-v0", action_mode="control", towns=[TOWN], vehicles=[0, 1],
                         pedestrians=[0, 1], reward={"max_speed": 8.0})
    try:
        config = env.unwrapped.config
        assert config.action_mode == "control" and config.towns == (TOWN,) and config.reward.max_speed == 8.0
        env.reset(seed=SEED)
        with pytest.raises(ValueError, match="within"):
            env.unwrapped.step(np.array([2.0, 0.0], np.float32))
        with pytest.raises(ValueError, match="finite"):
            env.unwrapped.step(np.array([np.nan, 0.0], np.float32))
    finally:
        env.close()
    with pytest.raises(ValueError, match="unknown setting"):
        PlanRLEnv(action_mod="plan")


def test_bev_in_traffic_shows_agents_where_the_world_puts_them(make_env):
    from common.sim.bev import world_to_pixels

    env = make_env(vehicles=(60, 61), pedestrians=(60, 61))
    env.reset(seed=0)
    driver = ScriptedDriver()
    seen = {6: 0, 10: 0}
    for _ in range(60):
        observation, *_ = env.step(driver.act(env.snapshot, env.route, "plan"))
        snapshot = env.snapshot
        ego = snapshot.ego
        for boxes, channel in ((snapshot.vehicles, 6), (snapshot.pedestrians, 10)):
            if len(boxes) == 0:
                continue
            centres = world_to_pixels(boxes.xy, ego.x, ego.y, ego.yaw, env.config.bev)
            inside = ((centres >= 2) & (centres < 190)).all(axis=1)
            for col, row in np.round(centres[inside]).astype(int):
                assert observation["bev"][channel, row, col] == 255  # each agent in view, in the t = 0 slice
                seen[channel] += 1
    assert seen[6] > 0 and seen[10] > 0
