"""What a researcher hands gymnasium.make: a BEV size alone, step limits from either side, render modes,
and the wrapper that gives Stable-Baselines3 the symmetric action box it expects."""

from __future__ import annotations

import dataclasses

import gymnasium
import numpy as np
import pytest

import common.sim  # noqa: F401  (registers PlanRL/Town-v0)
from common.config import ConfigError
from common.env_id import DEFAULT_ENV_ID
from common.sim.bev import COMPACT_BEV, BevConfig
from common.sim.env import EnvConfig, PlanRLEnv
from common.sim.scripted import ScriptedDriver

EMPTY = dict(towns=("grid_small",), vehicles=(0, 1), pedestrians=(0, 1))
SMOKE_ROUTE = dict(mode="eval", suite="procedural_smoke", route_index=0)


def test_a_bev_size_alone_keeps_the_papers_field():
    env = gymnasium.make(DEFAULT_ENV_ID, bev={"size_px": 96}, **EMPTY)
    try:
        assert env.unwrapped.config.bev == COMPACT_BEV  # 2.5 px/m: 38.4 m, the ego 8 m above the bottom
        assert env.observation_space["bev"].shape == (15, 96, 96)
    finally:
        env.close()
    assert BevConfig(size_px=144) == BevConfig().scaled(144)
    wide = BevConfig(size_px=96, pixels_per_metre=5.0)  # a 19.2 m field when asked for, lengths in metres
    assert (wide.ego_from_bottom_px, wide.route_thickness_px, wide.signal_thickness_px) == (40, 16, 6)


def test_a_bev_size_that_puts_the_ego_between_pixels_names_the_fields_to_set():
    with pytest.raises(ConfigError, match="set ego_from_bottom_px, or pixels_per_metre") as caught:
        PlanRLEnv(bev={"size_px": 100})
    assert "\n" not in str(caught.value)


def drive(env, steps: int) -> tuple[bool, dict]:
    driver = ScriptedDriver()
    env.reset(seed=0)
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(driver.act(env.unwrapped.snapshot, env.unwrapped.route, "plan"))
        if terminated or truncated:
            break
    return truncated, info


def test_both_step_limits_leave_the_route_record_of_the_cut_route():
    outside = gymnasium.make(DEFAULT_ENV_ID, max_episode_steps=3, **SMOKE_ROUTE)  # gymnasium's TimeLimit
    try:
        truncated, info = drive(outside, 3)
        record = outside.unwrapped.route_record
        assert truncated and "route_record" not in info  # the env never saw the limit
        assert record.route_id == "smoke_0" and 0 < record.route_completion < 100
        assert record.ended_by == "" and record.duration == pytest.approx(0.3)
    finally:
        outside.close()
    own = gymnasium.make(DEFAULT_ENV_ID, config=EnvConfig(max_episode_steps=3, **SMOKE_ROUTE))
    try:
        truncated, info = drive(own, 3)
        cut = dataclasses.replace(record, ended_by="step_limit")  # the env saw its own limit
        assert truncated and info["route_record"] == own.unwrapped.route_record == cut
    finally:
        own.close()


def test_training_has_no_route_record():
    env = PlanRLEnv(**EMPTY)
    try:
        assert env.route_record is None
        env.reset(seed=0)
        assert env.route_record is None
    finally:
        env.close()


def test_an_undeclared_render_mode_names_the_way_to_a_window():
    with pytest.raises(ValueError, match="render_mode='human'.*HumanRendering.*pygame"):
        PlanRLEnv(render_mode="human", **EMPTY)


@pytest.mark.parametrize("action_mode, low, high", [("plan", (-3.2, -3.5), (3.5, 3.5)),
                                                    ("control", (-1.0, -1.0), (1.0, 1.0))])
def test_rescale_action_gives_a_symmetric_unit_box_over_the_physical_ranges(action_mode, low, high):
    env = gymnasium.wrappers.RescaleAction(gymnasium.make(DEFAULT_ENV_ID, action_mode=action_mode, **EMPTY),
                                             np.float32(-1), np.float32(1))
    try:
        assert np.array_equal(env.action_space.low, [-1, -1]) and np.array_equal(env.action_space.high, [1, 1])
        np.testing.assert_allclose(env.action(np.array([-1.0, -1.0], np.float32)), low, rtol=1e-6)
        np.testing.assert_allclose(env.action(np.array([1.0, 1.0], np.float32)), high, rtol=1e-6)
        env.reset(seed=0)
        env.step(np.array([1.0, 0.0], np.float32))
    finally:
        env.close()


def test_the_world_setting_is_a_keyword_like_any_other(tmp_path):
    """``world`` is EnvConfig's world settings, also as a gymnasium.make keyword; the simulator the env drives
    is given as ``backend``."""
    env = gymnasium.make("PlanRL/Town-v0", world={"cache_dir": str(tmp_path)}, disable_env_checker=True)
    try:
        assert env.unwrapped.config.world.cache_dir == str(tmp_path)
    finally:
        env.close()
