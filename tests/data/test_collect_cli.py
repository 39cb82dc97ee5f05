"""planrl collect from the command line: bad input, resuming, --routes subsets and merging, checkpoints."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import pytest
import torch

from common.data import DrivingDataset, read_index
from common.data.index import new_index, write_index
from common.policy import Policy, PolicyConfig
from common.ppo.checkpoint import save_checkpoint
from common.ppo.update import Learner, PpoConfig
from common.sim.env import PlanRLEnv
from services.cli import main as cli

ROOT = Path(__file__).resolve().parents[2]


def run(capsys, *argv) -> tuple[int, str]:
    status = cli(["collect", "--no-progress", *map(str, argv)])
    captured = capsys.readouterr()
    return status, captured.out + captured.err


@pytest.mark.parametrize("argv, message", [
    (["--suite", "no_such_suite"], "unknown suite 'no_such_suite'"),
    (["--suite", "no_such_suite"], "nocrash_<empty|regular|dense>_<Town01|Town02>, leaderboard_training, "
                                   "leaderboard_testing (these need the CARLA data folder)"),
    (["--town", "no_such_town"], "unknown town 'no_such_town'"),
    (["--town", "grid_small", "--routes", "3-1"], "'3-1' runs backwards; write the lower index first, 1-3"),
    (["--town", "grid_small", "--routes", "12"], "outside the routes 0-9"),
    (["--town", "grid_small", "--routes", "a-b"], "indices like 0,3,7"),
    (["--town", "grid_small", "--envs", "0"], "at least 1"),
    ([], "--suite NAME"),
])
def test_bad_input_is_one_line_and_status_2(capsys, tmp_path, argv, message):
    status, text = run(capsys, "--policy", "scripted", "--out", tmp_path / "out", *argv)
    assert status == 2 and message in text and "Traceback" not in text
    assert not (tmp_path / "out").exists()


def test_bad_policy_and_out(capsys, tmp_path):
    status, text = run(capsys, "--policy", tmp_path / "missing.pt", "--town", "grid_small", "--out", tmp_path / "o")
    assert status == 2 and "missing.pt not found" in text
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    status, text = run(capsys, "--policy", tmp_path / "junk.pt", "--town", "grid_small", "--out", tmp_path / "o")
    assert status == 2 and "cannot read" in text
    (tmp_path / "file").write_text("x")
    status, text = run(capsys, "--policy", "scripted", "--town", "grid_small", "--out", tmp_path / "file")
    assert status == 2 and "is a file" in text
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "other.txt").write_text("x")
    status, text = run(capsys, "--policy", "scripted", "--town", "grid_small", "--out", tmp_path / "full")
    assert status == 2 and "not empty" in text
    status, text = run(capsys, "--policy", "scripted", "--town", "grid_small")
    assert status == 2 and "--out is needed" in text


def test_an_out_folder_of_other_settings_is_refused(capsys, tmp_path):
    write_index(tmp_path, new_index({"policy": "scripted", "town": "curvy_grid"}))
    status, text = run(capsys, "--policy", "scripted", "--town", "grid_small", "--out", tmp_path)
    assert status == 2 and "other settings" in text and "town: 'curvy_grid' -> 'grid_small'" in text


def test_merge_refuses_collections_of_other_settings(capsys, tmp_path):
    for name, town in (("a", "grid_small"), ("b", "curvy_grid")):
        (tmp_path / name).mkdir()
        write_index(tmp_path / name, new_index({"town": town, "routes": name}))
    status, text = run(capsys, "--merge", tmp_path / "a", tmp_path / "b", "--out", tmp_path / "all")
    assert status == 2 and "other settings" in text and "town" in text and "routes" not in text
    status, text = run(capsys, "--merge", tmp_path / "nothing", "--out", tmp_path / "all")
    assert status == 2 and "not a collection folder" in text


def _files(folder: Path) -> dict[str, tuple[int, int]]:
    return {p.name: (p.stat().st_ino, p.stat().st_mtime_ns) for p in folder.glob("*.h5")}


@pytest.mark.slow
def test_suite_subsets_resume_and_merge(capsys, tmp_path):
    common = ["--policy", "scripted", "--suite", "procedural_smoke", "--steps", "4"]
    status, text = run(capsys, *common, "--routes", "0-1", "--envs", "2", "--out", tmp_path / "a")
    assert status == 0, text
    index = read_index(tmp_path / "a")
    assert sorted(index["entries"]) == ["route_0000", "route_0001"]
    for number, entry in enumerate(sorted(index["entries"].values(), key=lambda e: e["key"])):
        assert entry["status"] == "done" and entry["steps"] == 4
        record = entry["record"]["route_record"]
        assert record["route_id"] == f"smoke_{number}" and record["route_completion"] < 100
        with h5py.File(tmp_path / "a" / entry["file"]) as file:
            assert json.loads(file.attrs["record_json"]) == entry["record"]
            assert file.attrs["route_id"] == f"smoke_{number}" and file.attrs["suite"] == "procedural_smoke"
            assert file["bev"].shape == (4, 15, 192, 192) and file["bev"].compression == "gzip"
    before = _files(tmp_path / "a")
    status, text = run(capsys, *common, "--routes", "0-1", "--out", tmp_path / "a")
    assert status == 0 and "2 of 2 already done" in text and _files(tmp_path / "a") == before
    (tmp_path / "a" / "route_0001.h5").unlink()  # listed as done, but gone: driven again
    status, text = run(capsys, *common, "--routes", "0-1", "--out", tmp_path / "a")
    assert status == 0 and "1 of 2 already done" in text
    assert _files(tmp_path / "a")["route_0000.h5"] == before["route_0000.h5"] and len(_files(tmp_path / "a")) == 2

    status, text = run(capsys, *common, "--routes", "2-", "--out", tmp_path / "b")
    assert status == 0, text
    status, text = run(capsys, "--merge", tmp_path / "a", tmp_path / "b", "--out", tmp_path / "all")
    assert status == 0, text
    data = DrivingDataset(tmp_path / "all")
    assert len(data) == 3 * 4 and [p.parent.name for p in data.paths] == ["a", "a", "b"]
    assert [data.attributes(k)["route_id"] for k in range(3)] == ["smoke_0", "smoke_1", "smoke_2"]


@pytest.mark.slow
def test_an_interrupted_collection_resumes(tmp_path):
    out = tmp_path / "out"
    command = [sys.executable, "-m", "services.cli", "collect", "--policy", "scripted", "--town", "grid_small",
               "--episodes", "3", "--steps", "150", "--out", str(out), "--no-progress"]
    # An ignored SIGINT is inherited, and Python then installs no Ctrl-C handler: in full-suite runs the
    # collection ran on through the interruption, so the child starts with the default disposition.
    process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        # one episode done and the next one being written: the interruption has a file to drop
        if (out / "index.json").is_file() and read_index(out)["entries"] and list(out.glob(".*.tmp")):
            break
        time.sleep(0.2)
    process.send_signal(signal.SIGINT)
    output, _ = process.communicate(timeout=60)
    assert process.returncode == 130, output
    assert "run the same command again to resume" in output
    finished = _files(out)
    assert 1 <= len(finished) < 3 and not list(out.glob(".*.tmp"))  # the file being written was dropped

    result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert f"{len(finished)} of 3 already done" in result.stderr
    after = _files(out)
    assert len(after) == 3 and {name: after[name] for name in finished} == finished


@pytest.mark.slow
def test_a_checkpoint_drives_with_its_run_settings(capsys, tmp_path):
    env = PlanRLEnv(action_mode="control", towns=["grid_small"])
    policy = Policy.build(PolicyConfig(), env.observation_space, env.action_space)
    env.close()
    run_config = {"env": {"action_mode": "control", "towns": ["curvy_grid"]}, "seed": 4}
    path = save_checkpoint(tmp_path / "run", Learner(policy, PpoConfig(), "cpu"), extra={"train_config": run_config})
    status, text = run(capsys, "--policy", path, "--town", "grid_small", "--episodes", "2", "--steps", "3",
                       "--sample", "--envs", "2", "--out", tmp_path / "out")
    assert status == 0, text
    data = DrivingDataset(tmp_path / "out")
    assert data.settings["action_mode"] == "control" and data.settings["sample"] is True
    assert len(data) == 6 and data[0]["features"].shape == (256,) and data[5]["beta_alpha"].shape == (2,)
    attributes = data.attributes(1)
    assert attributes["policy_run_config"] == run_config and attributes["sampled"] is True
    assert attributes["town"] == "grid_small" and attributes["seed"] == 1 and attributes["action_mode"] == "control"
    assert torch.all(data[0]["beta_alpha"] > 0) and torch.all(data[0]["action"].abs() <= 1)  # control bounds
