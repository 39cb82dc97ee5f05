"""The ablation's outputs: ablation.json, the ablation.md table and PNG learning curves.

Training figures come from each run's progress.csv (one row per update): the return and route completion
of the episodes that ended in the update, smoothed by a trailing mean over ``SMOOTHING`` updates.
"Final" is that mean over the last ``SMOOTHING`` logged updates; "best" is the highest such mean. The
table's DS, RC, SR and IP are ``planrl evaluate``'s scores of each run's newest checkpoint, i.e. at the
full, equal budget. Curves show the mean over seeds with the min-max band shaded.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from common.results import paper_columns

SMOOTHING = 5
"""Updates in the trailing mean of the training curves."""
RETURN, COMPLETION, DISTANCE = "episode_return", "episode_route_completion", "episode_distance_driven"
EVALUATION_COLUMNS = paper_columns("driving_score", "route_completion", "success_rate", "infraction_penalty")
"""The paper's Table I columns the evaluator gives."""
SAMPLED_COLUMNS = tuple(column.sampled(f"sampled_{column.key}") for column in EVALUATION_COLUMNS[:2])
"""The same scores with sampled actions (``--sampled``)."""


def read_progress(path: Path) -> dict[str, np.ndarray]:
    """Columns of a progress.csv as float arrays (NaN where a row has no value); {} when there is none."""
    if not path.exists():
        return {}
    with path.open(newline="") as stream:
        rows = list(csv.DictReader(stream))
    if not rows:
        return {}
    return {name: np.array([float(row[name]) if row.get(name) else math.nan for row in rows]) for name in rows[0]}


def smoothed_curve(progress: dict[str, np.ndarray], column: str) -> tuple[np.ndarray, np.ndarray]:
    """(env steps, trailing mean over SMOOTHING updates) of the rows that have a value in ``column``."""
    if column not in progress:
        return np.zeros(0), np.zeros(0)
    values = progress[column]
    keep = np.isfinite(values)
    steps, values = progress["step"][keep], values[keep]
    sums = np.concatenate([[0.0], np.cumsum(values)])
    index = np.arange(len(values))
    first = np.maximum(index - SMOOTHING + 1, 0)
    return steps, (sums[index + 1] - sums[first]) / (index + 1 - first)


def training_summary(progress: dict[str, np.ndarray]) -> dict[str, float | None]:
    _, returns = smoothed_curve(progress, RETURN)
    _, completion = smoothed_curve(progress, COMPLETION)
    return {
        "final_return": float(returns[-1]) if len(returns) else None,
        "best_return": float(returns.max()) if len(returns) else None,
        "final_route_completion": float(100 * completion[-1]) if len(completion) else None,
        "best_route_completion": float(100 * completion.max()) if len(completion) else None,
        "updates_logged": int(len(progress.get("step", []))),
    }


def mean_std(values: list[float | None], fmt: str) -> str:
    """'m ± s' over seeds (sample std), 'm' for one seed, '–' when no seed has a value."""
    present = [value for value in values if value is not None]
    if not present:
        return "–"
    if len(present) == 1:
        return fmt.format(present[0])
    return f"{fmt.format(np.mean(present))} ± {fmt.format(np.std(present, ddof=1))}"


def variant_rows(runs: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per variant: the seeds, and per table column the per-seed values (None where missing)."""
    rows: dict[str, dict[str, Any]] = {}
    for run in runs:
        row = rows.setdefault(run["variant"], {"seeds": [], "env_steps": []})
        row["seeds"].append(run["seed"])
        row["env_steps"].append(run["steps"])
        final = max(run["evaluations"], key=lambda score: score["env_steps"], default={})
        for key, _, _ in EVALUATION_COLUMNS + SAMPLED_COLUMNS:
            row.setdefault(key, []).append(final.get(key))
        for key in ("final_return", "best_return", "final_route_completion"):
            row.setdefault(f"train_{key}", []).append(run["training"][key])
    return rows


def table(rows: dict[str, dict[str, Any]]) -> str:
    sampled = [column for column in SAMPLED_COLUMNS
               if any(value is not None for row in rows.values() for value in row.get(column[0], []))]
    columns = (*EVALUATION_COLUMNS, *sampled)
    headers = ["Variant", "Seeds", "Env steps", *(header for _, header, _ in columns),
               "Train return (final)", "Train return (best)", "Train RC % (final)"]
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for variant, row in rows.items():
        cells = [variant, " ".join(map(str, row["seeds"])), mean_std(row["env_steps"], "{:.0f}")]
        cells += [mean_std(row[key], fmt) for key, _, fmt in columns]
        cells += [mean_std(row["train_final_return"], "{:.2f}"), mean_std(row["train_best_return"], "{:.2f}"),
                  mean_std(row["train_final_route_completion"], "{:.1f}")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _band(curves: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(steps, mean, min, max) over seeds on the steps all curves cover (interpolated between points)."""
    curves = [(steps, values) for steps, values in curves if len(steps)]
    end = min(steps[-1] for steps, _ in curves)
    grid = np.unique(np.concatenate([steps[steps <= end] for steps, _ in curves]))
    stacked = np.stack([np.interp(grid, steps, values) for steps, values in curves])
    return grid, stacked.mean(axis=0), stacked.min(axis=0), stacked.max(axis=0)


def plot(path: Path, title: str, ylabel: str, curves: dict[str, list[tuple[np.ndarray, np.ndarray]]]) -> bool:
    """One line per variant (mean over seeds, min-max shaded); False, and no file, when nothing to draw."""
    curves = {name: runs for name, runs in curves.items() if any(len(steps) for steps, _ in runs)}
    if not curves:
        return False
    import matplotlib

    matplotlib.use("Agg")  # files only: no display on training machines
    from matplotlib import pyplot

    figure, axes = pyplot.subplots(figsize=(7, 4.2), dpi=120)
    for name, runs in curves.items():
        steps, mean, low, high = _band(runs)
        (line,) = axes.plot(steps, mean, label=f"{name} ({len(runs)} seed{'s' if len(runs) > 1 else ''})",
                            marker="o" if len(steps) < 20 else None, markersize=3)
        axes.fill_between(steps, low, high, color=line.get_color(), alpha=0.2, linewidth=0)
    axes.set(title=title, xlabel="env steps", ylabel=ylabel)
    axes.grid(alpha=0.3)
    axes.legend()
    figure.tight_layout()
    figure.savefig(path)
    pyplot.close(figure)
    return True


def evaluation_curve(run: dict[str, Any], key: str) -> tuple[np.ndarray, np.ndarray]:
    """(env steps, score) of the run's scored checkpoints that have ``key``."""
    scored = [score for score in run["evaluations"] if key in score]
    return (np.array([score["env_steps"] for score in scored], float),
            np.array([score[key] for score in scored], float))


def write(out: Path, setup: dict[str, Any], runs: list[dict[str, Any]]) -> list[Path]:
    """ablation.json, ablation.md and the PNGs that have data, in ``out``; returns the paths written."""
    out.mkdir(parents=True, exist_ok=True)
    progress = {}
    for run in runs:
        progress[run["variant"], run["seed"]] = read_progress(Path(run["directory"]) / "progress.csv")
        run["training"] = training_summary(progress[run["variant"], run["seed"]])
        run["directory"] = str(run["directory"])
    rows = variant_rows(runs)
    written = []
    suite = (setup.get("evaluation") or {}).get("suite", "-")
    figures = {
        "training_return.png": ("Training return", "episode return (mean of 5 updates)",
                                lambda run: smoothed_curve(progress[run["variant"], run["seed"]], RETURN)),
        "training_route_completion.png": (
            "Training route completion", "route completion % (mean of 5 updates)",
            lambda run: (lambda s, v: (s, 100 * v))(*smoothed_curve(progress[run["variant"], run["seed"]], COMPLETION))),
        # Training routes are endless (extended as they run out), so completion is a fraction of a route
        # that keeps growing; the distance driven per episode says more there.
        "training_distance_driven.png": (
            "Training distance driven per episode", "metres (mean of 5 updates)",
            lambda run: smoothed_curve(progress[run["variant"], run["seed"]], DISTANCE)),
        "evaluation_driving_score.png": (
            f"Driving score on {suite} (the distributions' mode)", "driving score %",
            lambda run: evaluation_curve(run, "driving_score")),
        "evaluation_driving_score_sampled.png": (
            f"Driving score on {suite} (sampled actions)", "driving score %",
            lambda run: evaluation_curve(run, "sampled_driving_score")),
    }
    for name, (title, ylabel, curve) in figures.items():
        by_variant: dict[str, list] = {}
        for run in sorted(runs, key=lambda run: run["seed"]):
            run["evaluations"].sort(key=lambda score: score["env_steps"])
            by_variant.setdefault(run["variant"], []).append(curve(run))
        if plot(out / name, title, ylabel, by_variant):
            written.append(out / name)
    report = {**setup, "table": rows, "runs": runs, "figures": [path.name for path in written]}
    (out / "ablation.json").write_text(json.dumps(report, indent=1) + "\n")
    (out / "ablation.md").write_text(markdown(setup, rows, written) + "\n")
    return [out / "ablation.json", out / "ablation.md", *written]


def markdown(setup: dict[str, Any], rows: dict[str, dict[str, Any]], figures: list[Path]) -> str:
    evaluation = setup.get("evaluation")
    scored = (f"scored by `planrl evaluate` on {evaluation['suite']}"
              + (f" (routes {evaluation['routes']})" if evaluation.get("routes") else "") + " at the newest checkpoint"
              if evaluation else f"not scored ({setup.get('evaluation_skipped')})")
    lines = [
        "# Ablation at equal budget",
        "",
        f"{setup['steps']} env steps per run on {setup['env_id']}, preset {setup['preset']}, seeds "
        f"{' '.join(map(str, setup['seeds']))}; DS/RC/SR/IP {scored}. Mean ± std over seeds. Training "
        f"return and route completion: mean of the episodes of the last {SMOOTHING} updates.",
        "",
        table(rows),
        "",
        f"Command: `{setup['command']}`  ",
        f"Commit: {setup['git']['commit']}{' (with uncommitted changes)' if setup['git']['dirty'] else ''}",
    ]
    if setup.get("failures"):
        lines += ["", "Failed:", *(f"- {failure}" for failure in setup["failures"])]
    if figures:
        lines += ["", *(f"![{path.stem}]({path.name})" for path in figures)]
    return "\n".join(lines)
