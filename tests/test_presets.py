"""Presets bundle env, network and PPO settings; planrl up hands each service its part of them."""

import pytest

from common.config import ConfigError
from common.ppo.update import PRESETS as PPO_PRESETS
from common.presets import PRESETS, default_preset, get_preset, merged
from common.run_config import RunConfig
from common.sim.bev import COMPACT_BEV, BevConfig
from services.up import service_configs

TOY = "tests.toy_envs:PlanRLTest/TargetReach-v0"


def test_compact_settings_reach_every_service_as_the_preset_has_them():
    services = service_configs(RunConfig.load(None, ["preset=compact"]))
    learner, actor, evaluator = services["learner"], services["actor-0"], services["evaluator"]
    assert learner.preset == "compact" and learner.ppo == PPO_PRESETS["compact"]
    assert learner.policy == PRESETS["compact"].policy and learner.policy.encoder == "compact"
    assert learner.env.config.bev == COMPACT_BEV
    assert actor.policy.encoder == "compact" and actor.env.config.bev == COMPACT_BEV
    assert evaluator.env.config.bev == COMPACT_BEV
    assert evaluator.env.config.mode == "eval" and evaluator.env.config.suite == "procedural_eval"


def test_the_paper_preset_changes_nothing_and_toy_envs_keep_their_observation():
    paper = service_configs(RunConfig.load(None, ["preset=paper"]))
    assert paper["learner"].preset == "paper" and paper["learner"].ppo == PPO_PRESETS["paper"]
    assert paper["learner"].env.settings == {} and paper["actor-0"].env.settings == {}
    assert paper["actor-0"].policy == PRESETS["paper"].policy
    toy = service_configs(RunConfig.load(None, ["preset=compact", f"env_id={TOY!r}"]))
    assert all(config.env.settings == {} for config in toy.values())
    assert get_preset("paper").bev == BevConfig() and get_preset("small").ppo == PPO_PRESETS["small"]


def test_compact_is_the_cpu_default_and_up_paces_actors_by_its_update():
    assert default_preset(has_gpu=False) == "compact" and default_preset(has_gpu=True) == "paper"
    services = service_configs(RunConfig.load(None, ["preset=compact"]))
    assert services["actor-0"].steps_per_version == PPO_PRESETS["compact"].samples_per_update
    three = service_configs(RunConfig.load(None, ["preset=compact", "topology.actors=3", "learner.ppo.samples_per_update=301"]))
    assert [three[f"actor-{i}"].steps_per_version for i in range(3)] == [101] * 3
    with pytest.raises(ConfigError, match="unknown preset 'tiny'"):
        RunConfig.load(None, ["preset=tiny"])


def test_merged_lays_user_settings_over_the_preset_table_by_table():
    assert merged({"bev": {"size_px": 96, "pixels_per_metre": 2.5}, "towns": ["a"]},
                  {"bev": {"size_px": 144}, "vehicles": [0, 1]}) == {
        "bev": {"size_px": 144, "pixels_per_metre": 2.5}, "towns": ["a"], "vehicles": [0, 1]}


def test_an_env_setting_of_up_reaches_every_service_and_a_service_setting_only_its_own():
    services = service_configs(RunConfig.load(None, ["preset=compact", 'env.action_mode="control"',
                                                     "actor.segment_length=64"]))
    for name in ("learner", "actor-0", "evaluator"):
        assert services[name].env.config.action_mode == "control", name
    assert services["actor-0"].segment_length == 64


def test_eval_helpers_are_evaluators_in_the_helper_role_with_their_own_names():
    services = service_configs(RunConfig.load(None, ["preset=compact", "evaluation.helpers=2", "evaluator.num_envs=1"]))
    helpers = [services[f"evaluator-helper-{i}"] for i in range(2)]
    assert [h.evaluator_id for h in helpers] == ["helper-0", "helper-1"] and {h.role for h in helpers} == {"helper"}
    assert all(h.env == services["evaluator"].env and h.num_envs == 1 for h in helpers)
    assert services["evaluator"].role == "lead"
    with pytest.raises(ConfigError, match="a helper drives route suites"):  # a toy env has no routes to share
        service_configs(RunConfig.load(None, [f"env_id={TOY!r}", "evaluation.helpers=1"]))


@pytest.mark.parametrize("cores, threads, niceness", [(2, 1, 10), (16, 0, 0)])
def test_up_sizes_the_learner_and_evaluator_to_the_cores(monkeypatch, cores, threads, niceness):
    """Few cores: the learner on one torch thread, the evaluator niced; a setting of the run still wins."""
    monkeypatch.setattr("services.up.os.cpu_count", lambda: cores)
    services = service_configs(RunConfig.load(None, ["preset=compact"]))
    assert services["learner"].torch_threads == threads and services["evaluator"].niceness == niceness
    mine = service_configs(RunConfig.load(None, ["preset=compact", "learner.torch_threads=2", "evaluator.niceness=0"]))
    assert mine["learner"].torch_threads == 2 and mine["evaluator"].niceness == 0
