"""``python -m benchmarks.ablation`` end to end on the toy env: real short training runs, the table, the
JSON, the PNG curves, and resuming by rerunning the same command."""

import csv
import json
import subprocess
import sys

import pytest

from benchmarks.ablation import AblationError, choose_variants
from benchmarks.ablation_report import mean_std, smoothed_curve
from services.cli import COMMANDS
from tests.toy_envs import TARGET_REACH_ID

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


TOY = ["--env-id", f"tests.toy_envs:{TARGET_REACH_ID}", "--eval-every", "256", "--set", "ppo.samples_per_update=256"]


def ablation(tmp_path, *extra, env=TOY):
    command = [
        sys.executable, "-m", "benchmarks.ablation", *env, "--num-envs", "1", "--seeds", "0", "--preset", "small",
        "--set", "ppo.epochs=1", "--set", "policy.head_hidden=16",
        "--out", str(tmp_path / "out"), "--runs", str(tmp_path / "runs"), *extra,
    ]
    return subprocess.run(command, capture_output=True, text=True, timeout=600)


def progress_steps(run_dir):
    with (run_dir / "progress.csv").open(newline="") as stream:
        return [int(row["step"]) for row in csv.DictReader(stream)]


@pytest.mark.slow
def test_ablation_trains_each_variant_writes_table_json_curves_and_resumes(tmp_path):
    variants = ["--variant", "wide:arena_half_width=2.0", "--variant", "narrow:arena_half_width=1.1"]
    first = ablation(tmp_path, "--steps", "512", *variants)
    assert first.returncode == 0, first.stderr
    assert "checkpoints not scored" in first.stderr  # the evaluator scores Town routes, not the toy env
    runs = tmp_path / "runs"
    for name in ("wide_s0", "narrow_s0"):
        assert progress_steps(runs / name) == [256, 512]
        # every cadence checkpoint is kept for scoring, not only the newest few
        assert sorted(p.name for p in (runs / name / "checkpoints").iterdir()) == [
            "checkpoint_000000001.pt", "checkpoint_000000002.pt"]

    report = json.loads((tmp_path / "out" / "ablation.json").read_text())
    assert len(report["git"]["commit"]) == 40 and report["steps"] == 512
    assert report["variants"] == {"wide": ["arena_half_width=2.0"], "narrow": ["arena_half_width=1.1"]}
    by_name = {run["variant"]: run for run in report["runs"]}
    assert set(by_name) == {"wide", "narrow"}
    for run in by_name.values():
        assert run["steps"] == 512 and run["evaluations"] == []
        assert isinstance(run["training"]["final_return"], float)
        assert 0.0 <= run["training"]["final_route_completion"] <= 100.0
        [session] = run["training_commands"]
        assert session["from_steps"] == 0 and "--set env.arena_half_width=" in session["command"]
    wide_command = by_name["wide"]["training_commands"][0]["command"]
    assert "--set checkpoint_every=1" in wide_command and "--seed 0" in wide_command

    table = (tmp_path / "out" / "ablation.md").read_text()
    assert "| Variant | Seeds | Env steps | DS % | RC % | SR % | IP |" in table
    wide_row = next(line for line in table.splitlines() if line.startswith("| wide |"))
    assert f"{by_name['wide']['training']['final_return']:.2f}" in wide_row
    for name in ("training_return.png", "training_route_completion.png"):
        data = (tmp_path / "out" / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 5000, name
    for name in ("evaluation_driving_score.png", "training_distance_driven.png"):
        assert not (tmp_path / "out" / name).exists(), f"{name}: no data, so no figure"

    # Rerunning skips finished runs; a larger budget continues one from its newest checkpoint.
    again = ablation(tmp_path, "--steps", "512", *variants)
    assert again.returncode == 0, again.stderr
    assert again.stderr.count("finished (512 env steps), skipped") == 2
    assert progress_steps(runs / "wide_s0") == [256, 512]
    longer = ablation(tmp_path, "--steps", "768", variants[0], variants[1])
    assert longer.returncode == 0, longer.stderr
    assert "training 512 -> 768 env steps" in longer.stderr
    assert progress_steps(runs / "wide_s0") == [256, 512, 768]
    report = json.loads((tmp_path / "out" / "ablation.json").read_text())
    [run] = report["runs"]
    assert run["steps"] == 768 and [s["from_steps"] for s in run["training_commands"]] == [0, 512]


@pytest.mark.slow
@pytest.mark.skipif("evaluate" not in COMMANDS, reason="planrl evaluate is not in this checkout yet")
def test_ablation_scores_checkpoints_with_planrl_evaluate_once(tmp_path):
    # The smallest real Town run: one update of 64 steps, scored on the 120 m smoke route.
    town = ["--eval-every", "64", "--set", "ppo.samples_per_update=64", "--suite", "procedural_smoke", "--routes", "0"]
    first = ablation(tmp_path, "--steps", "64", "--variants", "plan", env=town)
    assert first.returncode == 0, first.stderr
    [run] = json.loads((tmp_path / "out" / "ablation.json").read_text())["runs"]
    [score] = run["evaluations"]
    first_score = score["driving_score"]
    assert score["env_steps"] == 64 and score["checkpoint"] == "checkpoint_000000001.pt"
    assert 0.0 <= score["driving_score"] <= 100.0 and 0.0 <= score["route_completion"] <= 100.0
    assert "--suite procedural_smoke" in score["command"] and "--routes 0" in score["command"]
    assert (tmp_path / "out" / "evaluation_driving_score.png").read_bytes().startswith(PNG_MAGIC)
    table = (tmp_path / "out" / "ablation.md").read_text()
    assert f"| plan | 0 | 64 | {score['driving_score']:.1f} |" in table
    again = ablation(tmp_path, "--steps", "64", "--variants", "plan", env=town)
    assert again.returncode == 0 and "scoring" not in again.stderr, again.stderr  # cached beside the run
    sampled = ablation(tmp_path, "--steps", "64", "--variants", "plan", "--sampled", env=town)
    assert sampled.returncode == 0 and sampled.stderr.count("scoring") == 1, sampled.stderr  # only the new mode
    [run] = json.loads((tmp_path / "out" / "ablation.json").read_text())["runs"]
    [score] = run["evaluations"]
    assert score["driving_score"] == first_score and 0.0 <= score["sampled_driving_score"] <= 100.0
    assert "--sample" in score["sampled_command"] and "DS % sampled" in (tmp_path / "out" / "ablation.md").read_text()


def test_variant_choice_and_bad_input():
    assert list(choose_variants(None, [])) == ["plan", "plan_no_kf", "control"]
    assert choose_variants(["control"], ["rule:action_mode=plan,rule_brake=true"]) == {
        "control": ("action_mode=control",), "rule": ("action_mode=plan", "rule_brake=true")}
    for names, custom in ((["nope"], []), (None, ["no_settings"]), (["plan"], ["plan:action_mode=plan"])):
        with pytest.raises(AblationError):
            choose_variants(names, custom)


def test_bad_options_are_reported_without_a_traceback(tmp_path):
    done = ablation(tmp_path, "--steps", "0")
    assert done.returncode == 2 and "--steps must be at least 1" in done.stderr and "Traceback" not in done.stderr


def test_table_cells_and_smoothing():
    assert mean_std([1.0, 3.0], "{:.1f}") == "2.0 ± 1.4"
    assert mean_std([2.0, None], "{:.1f}") == "2.0" and mean_std([None], "{:.1f}") == "–"
    import numpy as np

    steps, values = smoothed_curve({"step": np.arange(1.0, 8.0), "r": np.array([1, np.nan, 3, 5, 7, 9, 11.0])}, "r")
    assert list(steps) == [1, 3, 4, 5, 6, 7]
    # trailing mean over up to 5 logged values; the row without a value is skipped, not counted as 0
    assert list(values) == [1, 2, 3, 4, 5, 7]
