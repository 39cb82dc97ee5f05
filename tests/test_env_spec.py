"""EnvSpec: one typed value for the env in every config, written as the env_id and [env] a run.toml has."""

from __future__ import annotations

import pytest

from common.config import ConfigError, from_dict, read_file, to_dict, to_toml
from common.env_spec import EnvSpec
from services.actor.config import ActorConfig
from services.evaluator.config import EvaluatorConfig
from services.learner.config import LearnerConfig

TOY = "tests.toy_envs:PlanRLTest/TargetReach-v0"


@pytest.mark.parametrize("cls", [LearnerConfig, ActorConfig, EvaluatorConfig])
def test_a_service_config_reads_and_writes_env_id_and_an_env_table(cls, tmp_path):
    path = tmp_path / "service.toml"
    path.write_text('env_id = "PlanRL/Town-v0"\n[env]\naction_mode = "control"\n[env.bev]\nsize_px = 96\n')
    config = from_dict(cls, read_file(path))
    assert config.env == EnvSpec("PlanRL/Town-v0", {"action_mode": "control", "bev": {"size_px": 96}})
    assert config.env.config.action_mode == "control" and config.env.config.bev.size_px == 96
    table = to_dict(config)
    assert table["env_id"] == "PlanRL/Town-v0" and table["env"] == {"action_mode": "control", "bev": {"size_px": 96}}
    path.write_text(to_toml(table))
    assert from_dict(cls, read_file(path)) == config


@pytest.mark.parametrize("cls", [LearnerConfig, ActorConfig, EvaluatorConfig])
def test_a_wrong_env_setting_is_refused_by_every_service_config(cls):
    with pytest.raises(ConfigError, match="env: unknown setting.s. actin_mode"):
        from_dict(cls, {"env": {"actin_mode": "control"}})
    with pytest.raises(ConfigError, match="env.action_mode: 'steer' is not one of"):
        from_dict(cls, {"env": {"action_mode": "steer"}})
    with pytest.raises(ConfigError, match="env: expected a table of settings, got 3"):
        from_dict(cls, {"env": 3})


def test_another_envs_settings_are_its_own_and_unchecked():
    spec = from_dict(ActorConfig, {"env_id": TOY, "env": {"anything": 3}}).env
    assert spec.config is None and spec.settings == {"anything": 3} and not spec.planrl


def test_a_typed_spec_goes_in_as_it_is_and_env_id_beside_it_changes_only_the_id():
    spec = EnvSpec(settings={"rule_brake": True})
    assert from_dict(ActorConfig, {"env": spec}).env is spec
    moved = from_dict(ActorConfig, {"env": spec, "env_id": TOY}).env
    assert moved == EnvSpec(TOY, {"rule_brake": True})


def test_with_settings_lays_changes_over_table_by_table_and_checks_them():
    spec = EnvSpec(settings={"bev": {"size_px": 96}, "towns": ["grid_small"]})
    evaluation = spec.with_settings({"mode": "eval", "suite": "procedural_eval", "bev": {"pixels_per_metre": 2.5}})
    assert evaluation.config.mode == "eval" and evaluation.config.bev.size_px == 96
    assert evaluation.config.bev.pixels_per_metre == 2.5 and spec.config.mode == "train"
    with pytest.raises(ConfigError, match="evaluation needs a route suite"):
        spec.with_settings({"mode": "eval"})


def test_the_spec_keeps_its_own_copy_of_the_settings():
    given = {"action_mode": "control"}
    spec = EnvSpec(settings=given)
    given["action_mode"] = "plan"
    assert spec.settings == {"action_mode": "control"} and spec.config.action_mode == "control"


def test_a_services_start_up_line_still_names_its_env():
    from services.lifecycle import settings_line

    line = settings_line(from_dict(ActorConfig, {"env_id": TOY, "env": {"anything": 3}}))
    assert f"env_id={TOY!r}" in line and "env={'anything': 3}" in line
