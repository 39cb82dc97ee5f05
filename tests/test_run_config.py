"""RunConfig: one run's settings from a TOML file and overrides over the preset, checked once, and the
command-line options made from its fields."""

import argparse
import tomllib

import pytest

from common.cli_options import add_options, attribute_docs, given_overrides
from common.config import ConfigError, read_file, to_dict, to_toml
from common.ppo.update import PRESETS as PPO_PRESETS
from common.presets import PRESETS
from common.run_config import RunConfig, Topology, recorded_settings

TOY = "tests.toy_envs:PlanRLTest/TargetReach-v0"


def test_the_preset_lies_under_the_file_and_the_overrides(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text('preset = "compact"\ntotal_steps = 5000\n[ppo]\nepochs = 7\n[topology]\nactors = 2\n')
    config = RunConfig.load(path, ["ppo.learning_rate=3e-4"])
    assert config.preset == "compact" and config.total_steps == 5000 and config.topology.actors == 2
    assert config.ppo.epochs == 7 and config.ppo.learning_rate == 3e-4
    assert config.ppo.samples_per_update == PPO_PRESETS["compact"].samples_per_update
    assert config.policy == PRESETS["compact"].policy and config.env.settings["bev"]["size_px"] == 96


def test_auto_is_resolved_to_a_named_preset():
    assert RunConfig.load().preset in PRESETS
    assert RunConfig.load(None, ["preset=auto"], gpu=False).preset == "compact"
    assert RunConfig.load(None, ["preset=auto"], gpu=True).ppo == PPO_PRESETS["paper"]


def test_a_service_tables_run_wide_settings_are_the_runs():
    config = RunConfig.load(None, ["preset=paper", "learner.ppo.epochs=3", "learner.max_policy_lag=2",
                                   'actor.env.action_mode="control"'])
    assert config.ppo.epochs == 3 and config.learner == {"max_policy_lag": 2}
    assert config.env.settings == {"action_mode": "control"} and config.actor == {}


@pytest.mark.parametrize("overrides, message", [
    (["bogus=1"], "RunConfig: unknown setting(s) bogus; known: actor,"),
    (["topology.actorz=2"], "topology: unknown setting(s) actorz; known: actors,"),
    (["total_steps='many'"], "total_steps: expected an integer, got 'many'"),
    (["topology.actors=0"], "topology.actors must be at least 1, got 0"),
    (["ppo.epochs=1.5"], "ppo.epochs: expected an integer, got 1.5"),
    (["env.action_mod=1"], "env: unknown setting(s) action_mod; known: action_mode,"),
    (['env.action_mode="fly"'], "env.action_mode: 'fly' is not one of 'plan', 'control'"),
    (['run="a/b"'], "run name"),
    (["learner.preset=paper"], "learner.preset: a setting of the whole run; set it as preset instead"),
])
def test_a_wrong_setting_is_one_line_naming_its_key(overrides, message):
    with pytest.raises(ConfigError) as error:
        RunConfig.load(None, ["preset=compact", *overrides])
    assert message in str(error.value) and "\n" not in str(error.value)


def test_toy_envs_take_any_env_settings():
    assert RunConfig.load(None, [f"env_id={TOY!r}", "env.anything=3"]).env.settings == {"anything": 3}


def test_toml_round_trip_gives_the_same_config(tmp_path):
    config = RunConfig.load(None, ["preset=compact", 'env.action_mode="control"', "env.vehicles=[0, 10]",
                                   "evaluation.sampled=false", "actor.seed=3", "learner.intake_source_mib_per_s=inf"])
    path = tmp_path / "run.toml"
    path.write_text(to_toml(to_dict(config)))
    assert tomllib.loads(path.read_text())["evaluation"]["sampled"] is False
    assert RunConfig.load(path) == config
    assert read_file(path)["run"] == "default"


def test_changed_from_names_each_fixed_setting_that_differs():
    saved = RunConfig.load(None, ["preset=compact"])
    assert RunConfig.load(None, ["preset=compact", "total_steps=5", "topology.actors=3",
                                 'policy.bf16_convolutions="off"']).changed_from(saved) == []
    changed = RunConfig.load(None, ["preset=compact", "ppo.epochs=9", 'env.action_mode="control"']).changed_from(saved)
    assert changed == ["env.action_mode: None -> 'control'", f"ppo.epochs: {PPO_PRESETS['compact'].epochs} -> 9"]


def test_options_come_from_the_fields_with_todays_names():
    parser = argparse.ArgumentParser()
    add_options(parser, RunConfig)
    args = parser.parse_args(["--steps", "300", "--actors", "4", "--run-dir", "runs/x", "--eval-every", "0",
                              "--no-sampled", "--in-process-envs", "--env", 'action_mode="control"',
                              "--learner", "ppo.epochs=1", "--restart-window", "30", "--episodes", "2",
                              "--suite", "procedural_smoke", "--preset", "small"])
    assert sorted(given_overrides(args)) == sorted([
        'run_dir="runs/x"', 'preset="small"', "total_steps=300", 'env.action_mode="control"', "topology.actors=4",
        "topology.in_process_envs=true", 'evaluation.suite="procedural_smoke"', "evaluation.episodes=2",
        "evaluation.every=0", "evaluation.sampled=false", "restarts.window_s=30.0", "learner.ppo.epochs=1"])
    assert given_overrides(parser.parse_args([])) == []
    assert "Loopback port of the zenoh router. (default: 7447)" in parser.format_help().replace("\n", " ").replace("  ", " ")
    assert attribute_docs(Topology)["actors"].startswith("Actor processes")


def test_a_later_override_wins_wherever_it_was_given():
    assert RunConfig.load(None, ["learner.ppo.epochs=1", "ppo.epochs=2"]).ppo.epochs == 2
    assert RunConfig.load(None, ["ppo.epochs=2", "learner.ppo.epochs=1"]).ppo.epochs == 1


def test_a_learner_on_its_own_records_its_run_wide_settings_as_the_runs():
    from common.env_spec import EnvSpec
    from services.learner.config import LearnerConfig

    given = RunConfig.load(None, ["ppo.epochs=3"], gpu=False)
    assert recorded_settings(LearnerConfig(run_config=to_dict(given))) == to_dict(given)
    alone = recorded_settings(LearnerConfig(env=EnvSpec(settings={"action_mode": "control"}), preset="compact",
                                            total_steps=7))
    assert alone.keys() == {"env_id", "env", "preset", "total_steps", "init_from", "policy", "ppo"}
    assert alone["env"] == {"action_mode": "control"} and alone["total_steps"] == 7
