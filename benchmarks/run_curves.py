"""Curves of training runs: the return from their progress.csv and the evaluator's scores, as PNGs.

    python -m benchmarks.run_curves runs/up --out docs/results/carla_run
    python -m benchmarks.run_curves runs/k8 runs/k1 --out docs/results/egos_per_town   # side by side

Reads ``<run-dir>/progress.csv`` (one row per update) and ``<run-dir>/evaluation/results.jsonl`` (one
line per scored checkpoint) of each ``planrl up`` or ``planrl train`` run and writes
``training_return.png``, ``training_reward_per_step.png``, ``learning_rate.png``, ``approx_kl.png`` and
``evaluation_driving_score.png`` (by the mode and, where scored, by sampled actions; one line per run,
named after its folder, and per suite where a run was scored on several) to ``--out``, with
``evaluation.json``: the scores per run and checkpoint, for a table.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from benchmarks.ablation_report import RETURN, plot, read_progress, smoothed_curve


def scores(run_dir: Path) -> list[dict]:
    """Per scored checkpoint: its step and the headline columns, by the mode and sampled."""
    path = run_dir / "evaluation" / "results.jsonl"
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        result = json.loads(line)
        metrics = result["metrics"]
        rows.append({"step": result["step"], "suite": result["suite"],
                     **{key: metrics[key] for key in metrics if not key.startswith(("ended/", "infractions/", "sampled/ended/", "sampled/infractions/"))}})
    return sorted(rows, key=lambda row: row["step"])


def score_curves(rows: list[dict]) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """DS by step, a line per run, acting (mode, sampled) and, where the rows hold several, suite: a resumed
    run may change its suite, and scores of two suites do not compare."""
    suites = sorted({row["suite"] for row in rows})
    curves = {}
    for run in dict.fromkeys(row["run"] for row in rows):
        for suite in suites:
            scored = [row for row in rows if row["run"] == run and row["suite"] == suite]
            for kind, key in (("mode", "driving_score"), ("sampled", "sampled/driving_score")):
                label = f"{run}, {suite}, {kind}" if len(suites) > 1 else f"{run}, {kind}"
                curves[label] = [(np.array([row["step"] for row in scored if key in row], float),
                                  np.array([row[key] for row in scored if key in row], float))]
    return curves


def write(run_dirs: list[Path], out: Path) -> list[Path]:
    """The PNGs that have data and evaluation.json, in ``out``; returns the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    progress = {run_dir.name: read_progress(run_dir / "progress.csv") for run_dir in run_dirs}
    written = []
    if plot(out / "training_return.png", "training return (mean of 5 updates)", "episode return",
            {name: [smoothed_curve(rows, RETURN)] for name, rows in progress.items()}):
        written.append(out / "training_return.png")
    per_step = {}
    for name, rows in progress.items():
        if "episode_length" in rows and RETURN in rows:
            # Comparable when episodes are cut (shared towns restart every town_steps), unlike the return.
            rows["episode_reward_per_step"] = rows[RETURN] / rows["episode_length"]
            per_step[name] = [smoothed_curve(rows, "episode_reward_per_step")]
    if plot(out / "training_reward_per_step.png", "training reward per step (episode return / length)",
            "reward per step", per_step):
        written.append(out / "training_reward_per_step.png")
    if plot(out / "learning_rate.png", "learning rate (KL schedule)", "Adam step size",
            {name: [(rows["step"], rows["learning_rate"])] for name, rows in progress.items() if "learning_rate" in rows}):
        written.append(out / "learning_rate.png")
    # Beside the rate: where the approximate KL per update sits against the early-stop bound shows
    # whether the KL rule still has room or has lowered the rate until the policy hardly moves.
    if plot(out / "approx_kl.png", "approximate KL per update (mean of 5 updates)", "KL",
            {name: [smoothed_curve(rows, "approx_kl")] for name, rows in progress.items()}):
        written.append(out / "approx_kl.png")
    rows = [{"run": run_dir.name, **row} for run_dir in run_dirs for row in scores(run_dir)]
    suites = sorted({row["suite"] for row in rows})
    if plot(out / "evaluation_driving_score.png", f"driving score on {' and '.join(suites)}", "DS %",
            score_curves(rows)):
        written.append(out / "evaluation_driving_score.png")
    (out / "evaluation.json").write_text(json.dumps(rows, indent=1) + "\n")
    return [*written, out / "evaluation.json"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.run_curves", description=__doc__.split("\n")[0])
    parser.add_argument("run_dirs", type=Path, nargs="+", metavar="run_dir",
                        help="the runs' folders (planrl up --run-dir); each is a line named after its folder")
    parser.add_argument("--out", type=Path, required=True, help="folder for the PNGs and evaluation.json")
    args = parser.parse_args(argv)
    for run_dir in args.run_dirs:
        if not (run_dir / "progress.csv").is_file():
            print(f"run_curves: {run_dir} has no progress.csv", file=sys.stderr)
            return 2
    names = [run_dir.name for run_dir in args.run_dirs]
    if len(set(names)) < len(names):
        print(f"run_curves: the runs' folders need different names, got {', '.join(names)}", file=sys.stderr)
        return 2
    for path in write(args.run_dirs, args.out):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
