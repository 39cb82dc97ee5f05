"""Presets bundle env, network and PPO settings; planrl up hands each service its part of them."""

import pytest

from common.config import ConfigError, apply_overrides, from_dict
from common.ppo.update import PRESETS as PPO_PRESETS
from common.presets import PRESETS, default_preset, get_preset, merged, service_overrides
from common.sim.bev import COMPACT_BEV, BevConfig
from common.sim.env import EnvConfig
from services.actor.main import ActorConfig
from services.evaluator.main import EvaluatorConfig
from services.learner.main import LearnerConfig
from services.up import UpConfig, service_commands, service_settings


def built(cls, lines):
    return from_dict(cls, apply_overrides({}, lines))


def test_compact_overrides_rebuild_the_preset_in_every_service():
    learner = built(LearnerConfig, service_overrides("compact", "learner", "PlanRL/Town-v0"))
    assert learner.preset == "compact" and learner.ppo == PPO_PRESETS["compact"]
    assert learner.policy == PRESETS["compact"].policy and learner.policy.encoder == "compact"
    assert from_dict(EnvConfig, learner.env).bev == COMPACT_BEV
    actor = built(ActorConfig, service_overrides("compact", "actor", "PlanRL/Town-v0"))
    assert actor.policy.encoder == "compact" and from_dict(EnvConfig, actor.env).bev == COMPACT_BEV
    evaluator = built(EvaluatorConfig, service_overrides("compact", "evaluator", "PlanRL/Town-v0"))
    assert from_dict(EnvConfig, {**evaluator.env, "mode": "eval", "suite": "x"}).bev == COMPACT_BEV


def test_the_paper_preset_changes_nothing_but_its_name_and_toy_envs_keep_their_observation():
    assert service_overrides("paper", "learner", "PlanRL/Town-v0") == ['preset="paper"']
    assert service_overrides("paper", "actor", "PlanRL/Town-v0") == []
    assert not [line for line in service_overrides("compact", "actor", "tests.toy_envs:X-v0") if line.startswith("env.")]
    assert get_preset("paper").bev == BevConfig() and get_preset("small").ppo == PPO_PRESETS["small"]


def test_compact_is_the_cpu_default_and_up_paces_actors_by_its_update():
    assert default_preset(has_gpu=False) == "compact" and default_preset(has_gpu=True) == "paper"
    config = UpConfig(preset="compact")
    actor = service_commands(config, {})["actor-0"]
    assert f"steps_per_version={PPO_PRESETS['compact'].samples_per_update}" in actor
    assert 'policy.encoder="compact"' in actor and "env.bev.size_px=96" in actor
    with pytest.raises(ConfigError, match="unknown preset 'tiny'"):
        UpConfig(preset="tiny")


def test_merged_lays_user_settings_over_the_preset_table_by_table():
    assert merged({"bev": {"size_px": 96, "pixels_per_metre": 2.5}, "towns": ["a"]},
                  {"bev": {"size_px": 144}, "vehicles": [0, 1]}) == {
        "bev": {"size_px": 144, "pixels_per_metre": 2.5}, "towns": ["a"], "vehicles": [0, 1]}


def test_an_env_setting_of_up_reaches_every_service_before_its_own_settings():
    extra = service_settings(['action_mode="control"'], learner=[], actor=["segment_length=64"], evaluator=[])
    commands = service_commands(UpConfig(preset="compact"), extra)
    for name in ("learner", "actor-0", "evaluator"):
        assert 'env.action_mode="control"' in commands[name], name
    actor = commands["actor-0"]
    assert actor.index('env.action_mode="control"') < actor.index("segment_length=64")
