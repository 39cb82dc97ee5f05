"""Curves of one training run: the return from its progress.csv and the evaluator's scores, as PNGs.

    python -m benchmarks.run_curves runs/up --out docs/results/carla_run

Reads ``<run-dir>/progress.csv`` (one row per update) and ``<run-dir>/evaluation/results.jsonl`` (one
line per scored checkpoint) of a ``planrl up`` or ``planrl train`` run and writes ``training_return.png``,
``training_reward_per_step.png``, ``learning_rate.png`` and ``evaluation_driving_score.png`` (by the mode
and, where scored, by sampled actions) to ``--out``, with ``evaluation.json``: the scores per checkpoint,
for a table.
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


def write(run_dir: Path, out: Path) -> list[Path]:
    """The PNGs that have data and evaluation.json, in ``out``; returns the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    progress = read_progress(run_dir / "progress.csv")
    written = []
    name = run_dir.name
    if plot(out / "training_return.png", "training return (mean of 5 updates)", "episode return",
            {name: [smoothed_curve(progress, RETURN)]}):
        written.append(out / "training_return.png")
    if "episode_length" in progress and RETURN in progress:
        # Comparable when episodes are cut (shared towns restart every town_steps), unlike the return.
        progress["reward_per_step"] = progress[RETURN] / progress["episode_length"]
        if plot(out / "training_reward_per_step.png", "training reward per step (episode return / length)",
                "reward per step", {name: [smoothed_curve(progress, "reward_per_step")]}):
            written.append(out / "training_reward_per_step.png")
    if "learning_rate" in progress and plot(out / "learning_rate.png", "learning rate (KL schedule)", "Adam step size",
                                            {name: [(progress["step"], progress["learning_rate"])]}):
        written.append(out / "learning_rate.png")
    rows = scores(run_dir)
    curves = {f"{name}, {kind}": [(np.array([row["step"] for row in rows if key in row], float),
                                   np.array([row[key] for row in rows if key in row], float))]
              for kind, key in (("mode", "driving_score"), ("sampled", "sampled/driving_score"))}
    suite = rows[0]["suite"] if rows else ""
    if plot(out / "evaluation_driving_score.png", f"driving score on {suite}", "DS %", curves):
        written.append(out / "evaluation_driving_score.png")
    (out / "evaluation.json").write_text(json.dumps(rows, indent=1) + "\n")
    return [*written, out / "evaluation.json"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.run_curves", description=__doc__.split("\n")[0])
    parser.add_argument("run_dir", type=Path, help="the run's folder (planrl up --run-dir)")
    parser.add_argument("--out", type=Path, required=True, help="folder for the PNGs and evaluation.json")
    args = parser.parse_args(argv)
    if not (args.run_dir / "progress.csv").is_file():
        print(f"run_curves: {args.run_dir} has no progress.csv", file=sys.stderr)
        return 2
    for path in write(args.run_dir, args.out):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
