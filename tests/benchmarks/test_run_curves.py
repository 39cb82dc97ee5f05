"""Runs' curves from their progress.csv and the evaluator's results."""

from __future__ import annotations

import json

from benchmarks.run_curves import main, score_curves


def test_curves_and_scores_of_a_run(tmp_path):
    run = tmp_path / "run"
    (run / "evaluation").mkdir(parents=True)
    rows = ["step,episode_return,episode_length,learning_rate,approx_kl",
            *(f"{2048 * k},{10.0 * k},{20 * k},0.0001,0.01" for k in range(1, 8))]
    (run / "progress.csv").write_text("\n".join(rows) + "\n")
    results = [{"step": step, "suite": "procedural_eval",
                "metrics": {"driving_score": score, "sampled/driving_score": score / 2, "ended/blocked": 1.0}}
               for step, score in ((8192, 40.0), (4096, 20.0))]
    (run / "evaluation" / "results.jsonl").write_text("".join(json.dumps(result) + "\n" for result in results))

    assert main([str(run), "--out", str(tmp_path / "out")]) == 0
    names = {path.name for path in (tmp_path / "out").iterdir()}
    assert names == {"training_return.png", "training_reward_per_step.png", "learning_rate.png", "approx_kl.png",
                     "evaluation_driving_score.png", "evaluation.json"}
    scores = json.loads((tmp_path / "out" / "evaluation.json").read_text())
    assert [(row["run"], row["step"], row["driving_score"], row["sampled/driving_score"]) for row in scores] == [
        ("run", 4096, 20.0, 10.0), ("run", 8192, 40.0, 20.0)]
    assert "ended/blocked" not in scores[0]

    other = tmp_path / "other"  # a second run, without scores: a line of its own in the training curves
    other.mkdir()
    (other / "progress.csv").write_text("step,episode_return\n2048,1.0\n4096,2.0\n")
    assert main([str(run), str(other), "--out", str(tmp_path / "both")]) == 0
    assert [row["run"] for row in json.loads((tmp_path / "both" / "evaluation.json").read_text())] == ["run", "run"]
    assert (tmp_path / "both" / "training_return.png").stat().st_size > 0


def test_a_run_scored_on_two_suites_gets_a_line_for_each():
    rows = [{"run": "up", "step": step, "suite": suite, "driving_score": score}
            for step, suite, score in ((100, "regular", 90.0), (200, "regular", 95.0), (300, "dense", 60.0))]
    curves = {label: lines[0] for label, lines in score_curves(rows).items() if len(lines[0][0])}
    assert sorted(curves) == ["up, dense, mode", "up, regular, mode"]
    assert curves["up, regular, mode"][0].tolist() == [100, 200] and curves["up, dense, mode"][1].tolist() == [60]
    assert list(score_curves(rows[:2])) == ["up, mode", "up, sampled"]


def test_runs_of_the_same_folder_name_are_refused(tmp_path, capsys):
    for parent in ("a", "b"):
        (tmp_path / parent / "up").mkdir(parents=True)
        (tmp_path / parent / "up" / "progress.csv").write_text("step,episode_return\n2048,1.0\n")
    assert main([str(tmp_path / "a" / "up"), str(tmp_path / "b" / "up"), "--out", str(tmp_path / "out")]) == 2
    assert "need different names" in capsys.readouterr().err


def test_a_folder_without_a_run_is_refused(tmp_path, capsys):
    assert main([str(tmp_path), "--out", str(tmp_path / "out")]) == 2
    assert "has no progress.csv" in capsys.readouterr().err
