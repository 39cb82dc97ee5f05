"""planrl evaluate end to end on real SUMO: the table, the JSON file, bad input, unplannable routes."""

from __future__ import annotations

import hashlib
import json
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from common.env_id import WORLD_REVISION
from services import evaluate as command
from services.drivers import parse_routes
from tests.standing import standing_policy

SHORT = [[177.75, 230.65], [177.75, 250.65]]
"""20 m straight north on grid_small."""
SMOKE_0 = [[177.75, 230.65], [109.23, 287.75]]
"""120 m with a turn (procedural_smoke's first route)."""
NOWHERE = [[5000.0, 5000.0], [5010.0, 5000.0]]
"""Kilometres away from every lane: no route can be planned."""


def write_suite(path: Path, routes: list[tuple[str, list, int]]) -> Path:
    """A suite file of (id, waypoints, traffic count) routes on grid_small."""
    text = ""
    for k, (route_id, waypoints, traffic) in enumerate(routes):
        text += (f'[[route]]\nid = "{route_id}"\ntown = "grid_small"\nwaypoints = {waypoints}\n'
                 f"vehicles = {traffic}\npedestrians = {traffic}\nseed = {k}\n\n")
    path.write_text(text)
    return path


def run(capsys, *argv: str) -> tuple[int, str, str]:
    status = command.main([*argv, "--no-progress"])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


@pytest.mark.slow
def test_an_unplannable_route_scores_zero_and_the_suite_goes_on(tmp_path, capsys):
    suite = write_suite(tmp_path / "mixed.toml", [("nowhere", NOWHERE, 0), ("short", SHORT, 0)])
    out = tmp_path / "results" / "scripted.json"
    status, printed, _ = run(capsys, "--policy", "scripted", "--suite", str(suite), "--action-mode", "control",
                             "--out", str(out))
    assert status == 0
    assert "SR %" in printed and "DS %" in printed and "blocked/km" in printed
    assert "nowhere: not driven (RouteError" in printed
    report = json.loads(out.read_text())
    failed, driven = report["routes"]
    assert failed["route_id"] == "nowhere" and failed["ended_by"] == "failed"
    assert failed["driving_score"] == 0.0 and failed["route_completion"] == 0.0
    assert "from the nearest car lane" in failed["failure"]
    assert driven["route_id"] == "short" and driven["ended_by"] == "completed" and driven["success"] == 1
    assert driven["town"] == "grid_small" and driven["infractions"] == []
    assert report["summary"]["routes"] == 2 and report["summary"]["success_rate"] == 50.0
    assert report["failures"]["ended_by"] == {"completed": 1, "failed": 1, "blocked": 0, "route_deviation": 0,
                                              "timeout": 0, "step_limit": 0}
    assert report["env"]["action_mode"] == "control"


@pytest.mark.slow
def test_two_env_processes_give_the_records_of_one(tmp_path, capsys):
    # Traffic, so that anything a worker carries from one route to the next would show.
    suite = write_suite(tmp_path / "busy.toml", [("a", SMOKE_0, 15), ("b", SHORT, 15), ("c", SMOKE_0, 25)])
    reports = []
    for envs in ("1", "2"):
        out = tmp_path / f"envs{envs}.json"
        status, _, _ = run(capsys, "--suite", str(suite), "--envs", envs, "--out", str(out))
        assert status == 0
        reports.append(json.loads(out.read_text()))
    one, two = reports
    assert [r["route_id"] for r in two["routes"]] == ["a", "b", "c"]
    assert one["routes"] == two["routes"] and one["summary"] == two["summary"]


@pytest.mark.slow
def test_a_checkpoint_drives_in_the_mode_it_was_trained_in(tmp_path, capsys):
    import gymnasium as gym

    import common.sim  # noqa: F401  (registers PlanRL/Town-v0)
    from common.ppo.checkpoint import save_checkpoint
    from common.ppo.update import PRESETS, Learner

    env = gym.make("PlanRL/Town-v0", action_mode="plan")
    spaces = env.observation_space, env.action_space
    env.close()
    learner = Learner(standing_policy(*spaces), PRESETS["small"], "cpu", seed=0)
    # The run's env settings travel with the checkpoint; the training towns do not, a short blocked time
    # (an evaluation setting) does, which keeps the standing policy's route short.
    run_env = {"action_mode": "plan", "towns": ["grid_small"], "evaluation_rules": {"blocked_time": 3.0}}
    extra = {"train_config": {"env_id": "PlanRL/Town-v0", "env": run_env}}
    checkpoint = save_checkpoint(tmp_path / "checkpoints", learner, extra)
    suite = write_suite(tmp_path / "short.toml", [("short", SHORT, 0)])
    status, _, err = run(capsys, "--policy", str(checkpoint), "--suite", str(suite), "--action-mode", "control")
    assert status == 2 and "trained in plan mode" in err
    out = tmp_path / "policy.json"
    status, printed, _ = run(capsys, "--policy", str(checkpoint), "--suite", str(suite), "--out", str(out))
    assert status == 0 and "checkpoint" in printed
    report = json.loads(out.read_text())
    assert report["env"] == {"action_mode": "plan", "evaluation_rules": {"blocked_time": 3.0}, "mode": "eval",
                             "suite": str(suite)}
    (record,) = report["routes"]
    assert record["route_id"] == "short" and record["length"] > 0 and record["ended_by"] == "blocked"
    # Sampled actions are the policy's training behaviour: seeded per route, so they repeat, and not the mode's.
    sampled = []
    for name in ("sampled_1.json", "sampled_2.json"):
        status, printed, _ = run(capsys, "--policy", str(checkpoint), "--suite", str(suite), "--sample",
                                 "--out", str(tmp_path / name))
        assert status == 0 and "sampled actions" in printed
        sampled.append(json.loads((tmp_path / name).read_text())["routes"][0]["return"])
    assert sampled[0] == sampled[1] != record["return"]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["planrl-compact.pt", "planrl-carla.pt", "planrl-carla-6066k.pt"])
def test_the_shipped_models_drive_a_route(tmp_path, capsys, name):
    model = Path(__file__).parents[2] / "models" / name
    suite = write_suite(tmp_path / "smoke.toml", [("smoke_0", SMOKE_0, 0)])
    out = tmp_path / "shipped.json"
    status, _, _ = run(capsys, "--policy", str(model), "--suite", str(suite), "--sample", "--out", str(out))
    report = json.loads(out.read_text())
    assert status == 0 and report["env"]["action_mode"] == "plan"
    (record,) = report["routes"]
    assert record["ended_by"] == "completed" and record["route_completion"] == pytest.approx(100.0)
    assert report["policy_sha256"] == hashlib.sha256(model.read_bytes()).hexdigest()


@pytest.mark.slow
def test_repetitions_drive_each_route_with_other_traffic_and_print_mean_and_std(tmp_path, capsys):
    suite = write_suite(tmp_path / "busy.toml", [("a", SMOKE_0, 25), ("b", SHORT, 25)])
    out = tmp_path / "repeated.json"
    status, printed, _ = run(capsys, "--suite", str(suite), "--repetitions", "2", "--out", str(out))
    assert status == 0 and "±" in printed and "2 routes × 2 repetitions" in printed
    report = json.loads(out.read_text())
    assert [(r["route_id"], r["repetition"]) for r in report["routes"]] == [("a", 0), ("a", 1), ("b", 0), ("b", 1)]
    assert report["repetitions"] == 2 and report["summary"]["routes"] == 4
    assert "driving_score/std" in report["summary"] and report["policy_sha256"] is None
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).parent).stdout.strip()
    assert report["commit"].removesuffix("+dirty") == commit and report["world"] == WORLD_REVISION


@pytest.mark.slow
def test_a_nocrash_route_is_scored_on_its_carla_town(carla_dir, tmp_path, capsys):
    out = tmp_path / "nocrash.json"
    status, printed, _ = run(capsys, "--suite", "nocrash_empty_Town02", "--routes", "0", "--carla-dir",
                             str(carla_dir), "--action-mode", "control", "--out", str(out))
    assert status == 0 and "nocrash_empty_Town02" in printed
    (record,) = json.loads(out.read_text())["routes"]
    assert record["town"] == "Town02" and record["route_id"].startswith("Town02_")
    assert record["route_length"] > 100 and record["ended_by"]


@pytest.mark.slow
def test_a_killed_evaluation_run_again_drives_only_what_is_left(tmp_path, capsys):
    suite = write_suite(tmp_path / "three.toml", [("a", SHORT, 0), ("b", SMOKE_0, 0), ("c", SMOKE_0, 0)])
    out = tmp_path / "three.json"
    partial = tmp_path / "three.json.partial"
    argv = ["--suite", str(suite), "--out", str(out)]
    first = subprocess.Popen([sys.executable, "-m", "services.evaluate", *argv, "--no-progress"],
                             cwd=Path(command.__file__).parents[1], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while not (partial.exists() and len(partial.read_text().splitlines()) >= 2) and first.poll() is None:
        assert time.monotonic() < deadline, "the first route never finished"
        time.sleep(0.05)
    first.kill()
    first.communicate()
    assert not out.exists(), "killed after its first route, not at the end"
    (header, logged, *_) = partial.read_text().splitlines()
    assert json.loads(logged)["route_id"] == "a"

    status, printed, errors = run(capsys, *argv)
    assert status == 0 and "resuming: 1 drives found" in errors
    report = json.loads(out.read_text())
    assert [r["route_id"] for r in report["routes"]] == ["a", "b", "c"] and report["drives_resumed"] == 1
    assert report["routes"][0] == json.loads(logged) and report["summary"]["routes"] == 3
    assert not partial.exists()


def test_drives_of_another_evaluation_are_not_mixed_in(tmp_path, capsys):
    suite = write_suite(tmp_path / "one.toml", [("a", SHORT, 0)])
    partial = tmp_path / "one.json.partial"
    partial.write_text(json.dumps({"suite": str(suite), "policy_sha256": None, "sample": False, "seed": 7,
                                   "env": {}, "commit": "", "world": WORLD_REVISION}) + "\n")
    status, _, errors = run(capsys, "--suite", str(suite), "--out", str(tmp_path / "one.json"))
    assert status == 2 and "holds drives of another evaluation (seed, env, commit differ)" in errors
    partial.write_text("a line of something else\n")
    status, _, errors = run(capsys, "--suite", str(suite), "--out", str(tmp_path / "one.json"))
    assert status == 2 and "is not an interrupted evaluation's drives" in errors
    assert not (tmp_path / "one.json").exists()


def test_bad_input_is_a_message_and_status_2(tmp_path, capsys):
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"this is not a checkpoint")
    cases = [
        (["--suite", "no_such_suite"], "unknown suite 'no_such_suite'"),
        (["--suite", str(tmp_path / "missing.toml")], "not found"),
        (["--suite", "nocrash_dense_Town01", "--carla-dir", str(tmp_path / "no_carla")], "needs the CARLA data"),
        (["--suite", "procedural_smoke", "--routes", "0,x"], "--routes takes indices"),
        (["--suite", "procedural_smoke", "--routes", "7"], "outside the routes 0-2"),
        (["--suite", "procedural_smoke", "--envs", "0"], "--envs must be at least 1"),
        (["--suite", "procedural_smoke", "--repetitions", "0"], "--repetitions must be at least 1"),
        (["--suite", "procedural_smoke", "--policy", str(tmp_path / "none.pt")], "not found"),
        (["--suite", "procedural_smoke", "--policy", str(garbage)], "cannot read checkpoint"),
        (["--suite", "procedural_smoke", "--sample"], "--sample is for a checkpoint"),
        ([], "give --suite"),
    ]
    for argv, message in cases:
        status, _, err = run(capsys, *argv)
        assert status == 2, argv
        assert message in err and "Traceback" not in err, (argv, err)


def test_list_suites_names_the_shipped_ones(capsys):
    status, printed, _ = run(capsys, "--list-suites")
    assert status == 0 and "procedural_smoke" in printed.split()


def test_route_selections():
    assert parse_routes(None, 3) == [0, 1, 2]
    assert parse_routes("2, 0-1,2", 5) == [0, 1, 2]
    assert parse_routes("2-", 5) == [2, 3, 4]
    for bad in ("1-x", "a", "3-1", "5", "0,7-"):
        with pytest.raises(ValueError, match="--routes"):
            parse_routes(bad, 5)


def test_the_evaluate_and_readme_tables_print_the_papers_columns_alike():
    from benchmarks.baselines_table import table as baselines_table
    from common.results import PAPER_COLUMNS

    summary = {**{column.key: 12.345 for column in PAPER_COLUMNS}, "routes": 1, "km_driven": 1.0}
    header, values = command.table(summary).splitlines()[:2]
    assert re.split(r"\s{2,}", header.strip()) == [column.header for column in PAPER_COLUMNS]
    assert values.split() == [column.format.format(12.345) for column in PAPER_COLUMNS]
    readme_header = baselines_table(Path("/nowhere")).splitlines()[0]
    assert readme_header == "| suite | driver | " + " | ".join(c.header for c in PAPER_COLUMNS) + " | failure categories |"
