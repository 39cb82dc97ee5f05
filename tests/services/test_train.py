"""``planrl train --local`` end to end on the toy env: spawned env processes, checkpoints, CSV, resume."""

import csv
import signal
import subprocess
import sys
import time

import pytest
import torch

from common.config import ConfigError
from common.ppo.update import PRESETS
from common.run_config import RunConfig
from services import cli, train
from tests.toy_envs import TARGET_REACH_ID

TINY = [
    "--local", "--env-id", f"tests.toy_envs:{TARGET_REACH_ID}", "--num-envs", "2", "--seed", "1", "--no-progress",
    "--preset", "small",
    "--set", "ppo.samples_per_update=256", "--set", "ppo.epochs=2", "--set", "policy.head_hidden=32",
    "--set", "checkpoint_every=2",
]


def run_train(arguments):
    return subprocess.run(
        [sys.executable, "-m", "services.cli", "train", *arguments], capture_output=True, text=True, timeout=300
    )


def read_csv(path):
    with path.open(newline="") as stream:
        return list(csv.DictReader(stream))


def test_train_local_runs_writes_checkpoints_and_csv_then_resumes(tmp_path):
    run_dir = tmp_path / "run"
    first = run_train([*TINY, "--run-dir", str(run_dir), "--steps", "768"])
    assert first.returncode == 0, first.stderr
    checkpoints = sorted(p.name for p in (run_dir / "checkpoints").iterdir())
    assert checkpoints == ["checkpoint_000000002.pt", "checkpoint_000000003.pt"]
    rows = read_csv(run_dir / "progress.csv")
    assert [int(r["step"]) for r in rows] == [256, 512, 768]
    for column in ("loss/policy", "loss/value", "loss/entropy", "loss/exploration", "entropy", "approx_kl",
                   "clip_fraction", "explained_variance", "learning_rate", "episode_return", "episode_length",
                   "episode_route_completion", "events/collision"):
        assert column in rows[0] and rows[-1][column] != "", column
    assert any(p.name.startswith("events.out.tfevents") for p in (run_dir / "tensorboard").iterdir())
    extra = torch.load(run_dir / "checkpoints" / checkpoints[-1], weights_only=True)["extra"]
    assert extra["run_config"]["env_id"] == f"tests.toy_envs:{TARGET_REACH_ID}" and "train_config" not in extra
    assert extra["run_config"]["ppo"]["epochs"] == 2 and extra["run_config"]["preset"] == "small"

    second = run_train([*TINY, "--run-dir", str(run_dir), "--steps", "1024"])
    assert second.returncode == 0, second.stderr
    assert "resumed from" in second.stderr and "checkpoint_000000003.pt" in second.stderr
    assert [int(r["step"]) for r in read_csv(run_dir / "progress.csv")] == [256, 512, 768, 1024]
    assert (run_dir / "checkpoints" / "checkpoint_000000004.pt").exists()

    third = run_train([*TINY, "--run-dir", str(run_dir), "--steps", "256", "--fresh"])
    assert third.returncode == 0, third.stderr
    assert "resumed" not in third.stderr
    assert sorted(p.name for p in (run_dir / "checkpoints").iterdir()) == ["checkpoint_000000001.pt"]
    assert [int(r["step"]) for r in read_csv(run_dir / "progress.csv")] == [256]


def test_a_new_run_starts_from_another_runs_policy_and_says_so(tmp_path):
    first = run_train([*TINY, "--run-dir", str(tmp_path / "first"), "--steps", "512"])
    assert first.returncode == 0, first.stderr
    policy = tmp_path / "first" / "checkpoints" / "checkpoint_000000002.pt"
    second = run_train([*TINY, "--run-dir", str(tmp_path / "second"), "--steps", "1024", "--init-from", str(policy)])
    assert second.returncode == 0, second.stderr
    assert f"started from {policy} at 512 env steps" in second.stderr
    assert [int(r["step"]) for r in read_csv(tmp_path / "second" / "progress.csv")] == [768, 1024]
    assert sorted(p.name for p in (tmp_path / "second" / "checkpoints").iterdir()) == ["checkpoint_000000004.pt"]

    other = run_train([*TINY, "--run-dir", str(tmp_path / "third"), "--steps", "1024", "--init-from", str(policy),
                       "--set", "policy.head_hidden=16"])
    assert other.returncode == 2
    assert other.stderr.strip().splitlines()[-1] == (
        f"planrl train: cannot start from {policy}: its network (preset small) is not this run's "
        "(policy.head_hidden: 32 -> 16); start the run with the file's preset and settings")


def test_sigterm_saves_a_checkpoint_before_the_run_stops(tmp_path):
    run_dir = tmp_path / "run"
    process = subprocess.Popen([sys.executable, "-m", "services.cli", "train", *TINY, "--run-dir", str(run_dir),
                                "--steps", "1000000", "--set", "checkpoint_every=1000"],
                               stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not (run_dir / "progress.csv").exists() or len(read_csv(run_dir / "progress.csv")) < 2:
            assert time.monotonic() < deadline and process.poll() is None, "no update logged"
            time.sleep(0.2)
        process.send_signal(signal.SIGTERM)
        _, stderr = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 130 and "interrupted; saved" in stderr, stderr
    assert list((run_dir / "checkpoints").iterdir())  # none was due before update 1000


def test_train_without_local_explains_itself(capsys):
    assert cli.main(["train"]) == 2
    assert "--local" in capsys.readouterr().err


def test_bad_settings_are_reported(capsys):
    assert train.main(["--local", "--set", "ppo.epochs=0"]) == 2
    assert "ppo.epochs must be positive" in capsys.readouterr().err


def test_config_presets_file_and_overrides_stack(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text('[ppo]\nepochs = 7\n[env]\naction_mode = "control"\n[topology]\nactors = 3\n')
    config = train.build_config("small", path, ["ppo.minibatch_size=64", "num_envs=3"], "cpu")
    assert config.num_envs == 3 and config.env.settings == {"action_mode": "control"} and config.device == "cpu"
    assert config.ppo.epochs == 7 and config.ppo.minibatch_size == 64
    assert config.ppo.samples_per_update == PRESETS["small"].samples_per_update
    assert config.segment_length == 683  # ceil(2048 / 3)
    assert config.run_config["topology"]["actors"] == 3 and config.run_config["ppo"]["epochs"] == 7
    cpu_default = train.build_config("auto", None, ["env.towns=['grid_small']"], "cpu")
    assert cpu_default.preset == "compact" and cpu_default.ppo == PRESETS["compact"]
    assert cpu_default.policy.encoder == "compact"
    # the preset's BEV lies under the user's env settings, merged table by table
    assert cpu_default.env.settings == {"bev": {"size_px": 96, "pixels_per_metre": 2.5, "ego_from_bottom_px": 20,
                                       "route_thickness_px": 8, "signal_thickness_px": 3}, "towns": ["grid_small"]}
    assert train.build_config("compact", None, ["env.bev.size_px=144"], "cpu").env.settings["bev"]["size_px"] == 144
    toy = train.build_config("compact", None, ["env_id='tests.toy_envs:PlanRLTest/TargetReach-v0'"], "cpu")
    assert toy.env.settings == {} and toy.policy.encoder == "compact"  # a toy env keeps its own observation
    with pytest.raises(ConfigError, match="does not exist"):
        train.build_config("paper", tmp_path / "missing.toml", [], None)


def test_train_reads_an_up_runs_run_toml_and_its_preset(tmp_path, capsys):
    from services import up

    run = RunConfig.load(None, [f"run_dir={str(tmp_path / 'up')!r}", "preset=small", "ppo.epochs=3",
                                "env.vehicles=[0, 10]", "total_steps=5000"])
    up.write_run(run)
    config = train.build_config(None, tmp_path / "up" / "run.toml", ["seed=4"], "cpu")
    assert config.preset == "small" and config.ppo == run.ppo and config.policy == run.policy
    assert config.env == run.env and config.total_steps == 5000 and config.seed == 4
    assert train.main(["--local", "--config", str(tmp_path / "up" / "run.toml"), "--set", "topology.actrs=2"]) == 2
    assert "topology: unknown setting(s) actrs" in capsys.readouterr().err


def test_a_device_torch_does_not_know_is_one_line(capsys):
    assert train.main(["--local", "--device", "toaster", "--preset", "auto"]) == 2
    assert capsys.readouterr().err.startswith("planrl train: device: ")
