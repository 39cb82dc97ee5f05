"""``planrl up``'s settings: one RunConfig from --config, options and --set, checked before anything starts,
written to <run-dir>/run.toml, reused on resume, and handed to each service as its own config file."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from common.config import read_file
from common.ppo.checkpoint import latest_checkpoint
from common.run_config import RunConfig, Topology
from services import up
from tests.services.conftest import TOY_ENV
from tests.services.test_up_faults import run_up, up_argv


def refusal(capsys, argv: list[str]) -> str:
    assert up.main(argv) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "Traceback" not in error, error
    return error


def test_a_config_file_with_a_bad_key_is_one_line_and_exit_2(tmp_path, capsys):
    path = tmp_path / "run.toml"
    path.write_text(f'env_id = "{TOY_ENV}"\n[topology]\nactors = 2\nenvs_per_actr = 3\n')
    error = refusal(capsys, ["--config", str(path), "--run-dir", str(tmp_path / "run")])
    assert error.startswith("planrl up: topology: unknown setting(s) envs_per_actr; known: actors,"), error
    assert not (tmp_path / "run").exists()


def test_a_setting_a_service_refuses_stops_up_before_anything_starts(tmp_path, capsys):
    error = refusal(capsys, ["--run-dir", str(tmp_path / "run"), "--env-id", TOY_ENV, "--actor", "segmnt_length=64"])
    assert "planrl up: actor: unknown setting(s) segmnt_length; known: actor_id," in error
    error = refusal(capsys, ["--run-dir", str(tmp_path / "run"), "--env-id", TOY_ENV, "--evaluator", "episodes=0"])
    assert "episodes must be at least 1, got 0" in error
    assert not (tmp_path / "run").exists()


def test_an_env_that_cannot_be_made_stops_up_before_anything_starts(tmp_path, capsys):
    for env_id, says in (("no_such_module:PlanRLTest/TargetReach-v0", "its module no_such_module is neither installed"),
                         ("tests.toy_envs:PlanRLTest/NoSuch-v0", "NoSuch"), ("NoSuchSpace/Env-v0", "NoSuchSpace")):
        error = refusal(capsys, ["--run-dir", str(tmp_path / "run"), "--env-id", env_id])
        assert f"planrl up: env {env_id!r} cannot be made: " in error and says in error, error
    assert not (tmp_path / "run").exists()


def test_a_resumed_run_keeps_its_run_toml_and_refuses_other_fixed_settings(tmp_path, capsys):
    run_dir = tmp_path / "run"
    up.write_run(RunConfig.load(None, [f"run_dir={str(run_dir)!r}", f"env_id={TOY_ENV!r}", "preset=compact",
                                       "ppo.epochs=1", "topology.actors=2"]))
    resumed = up.load_run_config(None, [f"run_dir={str(run_dir)!r}", "total_steps=99", "topology.actors=3"])
    assert resumed.env.id == TOY_ENV and resumed.ppo.epochs == 1 and resumed.total_steps == 99
    assert resumed.topology.actors == 3
    error = refusal(capsys, ["--run-dir", str(run_dir), "--preset", "paper", "--set", "ppo.epochs=2"])
    assert "was started with other settings (preset: 'compact' -> 'paper'; ppo.epochs: 1 -> 2)" in error, error


def test_a_run_dir_copied_elsewhere_is_its_own_and_a_broken_run_toml_is_named(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    up.write_run(RunConfig.load(None, ["run_dir='a'", f"env_id={TOY_ENV!r}"]))
    Path("runs/up").mkdir(parents=True)
    Path("runs/up/run.toml").write_text(Path("a/run.toml").read_text())
    copied = up.load_run_config(None, [])  # the default --run-dir, runs/up, holds a's run.toml
    assert copied.run_dir == "runs/up" and copied.env.id == TOY_ENV
    Path("b").mkdir()
    (tmp_path / "b" / "run.toml").write_text("[topology]\nactors = -1\n")
    error = refusal(capsys, ["--run-dir", str(tmp_path / "b")])
    assert f"{tmp_path / 'b' / 'run.toml'}: topology.actors must be at least 1, got -1" in error, error


def test_a_policy_to_start_from_that_is_not_there_is_named_before_anything_starts(tmp_path, capsys):
    error = refusal(capsys, ["--run-dir", str(tmp_path / "run"), "--init-from", str(tmp_path / "gone.pt")])
    assert error == f"planrl up: init_from: {tmp_path / 'gone.pt'} is not a file\n", error


def test_each_service_gets_its_own_config_file(tmp_path):
    run = RunConfig.load(None, [f"run_dir={str(tmp_path)!r}", f"env_id={TOY_ENV!r}", "preset=compact",
                                "actor.wire.client_wait_s=5.0", "topology.actors=2", "init_from='models/x.pt'"])
    files = up.write_run(run)
    assert sorted(files) == ["actor-0", "actor-1", "evaluator", "learner"]
    commands = up.service_commands(run, files)
    assert commands["actor-1"][-2:] == ["--config", str(tmp_path / "services" / "actor-1.toml")]
    assert commands["actor-1"][3] == "actor" and "--connect" in commands["actor-1"]
    actor = read_file(files["actor-1"])
    assert actor["actor_id"] == "actor-1" and actor["policy"]["encoder"] == "compact"
    assert actor["wire"] == {"client_wait_s": 5.0} and "wire" not in read_file(files["learner"])
    assert RunConfig.load(tmp_path / "run.toml") == run
    assert read_file(files["learner"])["run_config"]["topology"]["actors"] == 2
    assert read_file(files["learner"])["init_from"] == "models/x.pt" and "init_from" not in actor
    assert sorted(up.write_run(dataclasses.replace(run, topology=Topology(actors=1)))) == ["actor-0", "evaluator", "learner"]
    assert not (tmp_path / "services" / "actor-1.toml").exists()


@pytest.mark.slow
def test_up_writes_run_toml_resumes_with_it_and_records_it_in_checkpoints(tmp_path, endpoint):
    run_dir, port = tmp_path / "run", endpoint.rsplit(":", 1)[1]
    config = tmp_path / "mine.toml"
    config.write_text(f'env_id = "{TOY_ENV}"\ntotal_steps = 512\n[ppo]\nsamples_per_update = 256\nepochs = 1\n'
                      "[topology]\nin_process_envs = true\n[evaluation]\nepisodes = 2\nwait_s = 60.0\n"
                      "[learner]\ntorch_threads = 1\n[actor]\nsegment_length = 32\n[evaluator]\nnum_envs = 1\n")
    command = [sys.executable, "-m", "services.cli", "up", "--run-dir", str(run_dir), "--port", port]
    done = run_up([*command, "--config", str(config)], 120)
    assert done.returncode == 0, done.stderr
    saved = read_file(run_dir / "run.toml")
    assert saved["total_steps"] == 512 and saved["ppo"]["samples_per_update"] == 256 and saved["env_id"] == TOY_ENV
    payload = torch.load(latest_checkpoint(run_dir / "checkpoints"), weights_only=True)
    assert payload["extra"]["run_config"]["ppo"]["epochs"] == 1 and "learner_config" not in payload["extra"]
    assert payload["learner"]["env_steps"] >= 512

    # Run again with neither the file nor the env: the same run goes on, from its run.toml.
    done = run_up([*command, "--steps", "1024"], 120)
    assert done.returncode == 0, done.stderr
    assert "resumed from" in (run_dir / "logs" / "learner.log").read_text()
    assert read_file(run_dir / "run.toml")["total_steps"] == 1024

    # A run dir from before run.toml: the learner itself refuses other PPO settings, and the run stops.
    (run_dir / "run.toml").unlink()
    done = run_up(up_argv(run_dir, endpoint, "--set", "ppo.epochs=2"), 120)
    assert done.returncode == 2 and "learner refused its settings" in done.stderr, done.stderr
    assert "other PPO settings" in done.stderr


def test_up_builds_the_service_configs_without_importing_the_services(tmp_path):
    overrides = [f"env_id={TOY_ENV!r}", f"run_dir={str(tmp_path)!r}"]
    code = (f"import sys; from common.run_config import RunConfig; from services import up; "
            f"up.service_configs(RunConfig.load(None, {overrides!r}, gpu=False)); "
            f"print(sorted(m for m in sys.modules if m.startswith('services.') and m.endswith('.main')))")
    shown = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert shown.strip() == "[]", shown
