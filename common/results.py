"""Durable evaluation results: one JSON line per evaluated checkpoint, appended and fsync'ed.

Each line also names the commit the evaluator ran on, the world's revision (``WORLD_REVISION``) and the
sha256 of the checkpoint bytes it scored.
A restarted evaluator reads the file back and does not evaluate a checkpoint again. A torn last line
(the process died mid-write) is ignored with a warning. The best checkpoint is the one with the highest
score among those within the env-step budget (paper: the best within 10M steps) that were scored like
the new ones: on the same suite, in the same revision of the world. Its file is copied beside the results
as ``best.pt`` so it survives the learner's pruning of old checkpoints. Results scored on another suite (a
resumed run may change it) or in an older world (or before lines named it) stay on file and in the
tables, but do not compete: after such a change, the first checkpoint scored the new way becomes the best.

The evaluator service writes the store; ``planrl serial`` keeps one too, and ``planrl results``,
``planrl up`` and serial print results with ``format_table``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import subprocess
from pathlib import Path
from typing import NamedTuple

from common.atomic_file import write_atomically
from common.env_id import WORLD_REVISION
from common.json_lines import append_json, cut_torn_line
from common.wire.schema import EvaluationResult, WireError

log = logging.getLogger(__name__)

SCORE_METRICS = ("driving_score", "mean_return")
"""The score that ranks checkpoints: the leaderboard's driving score where the suite reports it, else
the mean episode return (toy envs)."""


def code_commit() -> str:
    """The git commit of the code running (the checkout this package lies in), "+dirty" appended when
    tracked files differ from it; "unknown" outside a git checkout or without git."""
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True,
                                timeout=10, check=True).stdout.strip()
        changed = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                                 capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"{commit}+dirty" if changed else commit or "unknown"


def sha256_of(data: bytes | str | Path) -> str:
    """Hex sha256 of ``data``, or of the file at a path."""
    if isinstance(data, (str, Path)):
        digest = hashlib.sha256()
        with open(data, "rb") as stream:
            for block in iter(lambda: stream.read(1 << 20), b""):
                digest.update(block)
        return digest.hexdigest()
    return hashlib.sha256(data).hexdigest()


def score_of(result: EvaluationResult) -> float:
    for name in SCORE_METRICS:
        if name in result.metrics:
            return float(result.metrics[name])
    raise ValueError(f"result of step {result.step} has none of the score metrics {SCORE_METRICS}")


def result_to_json(result: EvaluationResult) -> dict:
    return {
        "step": result.step,
        "version": result.version,
        "checkpoint": result.checkpoint,
        "suite": result.suite,
        "metrics": dict(result.metrics),
        "routes": [dict(record) for record in result.routes],
        "evaluated_at": result.evaluated_at,
    }


_PROVENANCE = ("commit", "world", "policy_sha256")
"""Keys of a results.jsonl line beside the EvaluationResult's own fields."""


def result_from_json(data: dict) -> EvaluationResult:
    fields = {key: value for key, value in data.items() if key not in _PROVENANCE}
    return EvaluationResult(**{**fields, "routes": tuple(data["routes"])})


class ResultStore:
    """Results by checkpoint step, backed by ``<directory>/results.jsonl``."""

    def __init__(self, directory: str | Path, step_budget: int, suite: str = "", world: int = WORLD_REVISION) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.path = self.directory / "results.jsonl"
        self.best_path = self.directory / "best.pt"
        self.step_budget = step_budget
        self.commit = code_commit()
        """The commit of the code writing this store's new lines."""
        self.suite = suite
        """The suite new results are scored on; only results of it compete for best. Empty: any suite."""
        self.world = world
        """The world's revision new lines are scored in; only results of it compete for best."""
        self._results: dict[int, EvaluationResult] = {}
        self._worlds: dict[int, int | None] = {}
        for number, line in cut_torn_line(self.path):
            try:
                data = json.loads(line)
                result = result_from_json(data)
            except (json.JSONDecodeError, TypeError, KeyError, WireError) as error:
                log.warning("%s line %d unreadable, ignored: %s", self.path, number, error)
                continue
            self._results[result.step] = result
            self._worlds[result.step] = data.get("world")
        apart = len(self._results) - len(self._competing())
        if apart:
            log.info("%s: %d of %d results were scored on another suite than %s or in another world than "
                     "revision %d; they do not compete for best", self.path, apart, len(self._results),
                     self.suite or "any", self.world)

    def __contains__(self, step: int) -> bool:
        return step in self._results

    def __len__(self) -> int:
        return len(self._results)

    def get(self, step: int) -> EvaluationResult | None:
        return self._results.get(step)

    def all(self) -> list[EvaluationResult]:
        return [self._results[step] for step in sorted(self._results)]

    def best(self) -> EvaluationResult | None:
        """Highest score within the step budget among those scored like new ones; the earlier checkpoint wins
        a tie."""
        within = [r for r in self._competing() if r.step <= self.step_budget]
        return max(within, key=score_of) if within else None

    def _competing(self) -> list[EvaluationResult]:
        return [r for r in self.all() if self._worlds[r.step] == self.world and self.suite in ("", r.suite)]

    def select(self, best: bool = False, step: str | None = None) -> list[EvaluationResult]:
        """A results query's answer: the best result (naming best.pt where it is on disk), the result of
        ``step``, or every result. ValueError when ``step`` is not an integer."""
        if best:
            found = self.best()
            if found is not None and self.best_path.is_file():
                found = dataclasses.replace(found, checkpoint=str(self.best_path.absolute()))
        elif step is not None:
            try:
                found = self.get(int(step))
            except ValueError:
                raise ValueError(f"step must be an integer, got {step!r}") from None
        else:
            return self.all()
        return [found] if found is not None else []

    def add(self, result: EvaluationResult, checkpoint: bytes | None = None) -> bool:
        """Store ``result`` durably; True when it became the best, and then ``checkpoint`` (the bytes that
        were scored) is written to best.pt: the learner may have pruned the file since."""
        previous = self.best()
        self._results[result.step] = result
        self._worlds[result.step] = self.world
        became_best = self.best() is result and result is not previous
        try:
            # best.pt first: a crash between the two writes then re-evaluates this checkpoint on restart
            # (its result is not on file) instead of leaving a best result without its best.pt.
            if became_best and checkpoint is not None:
                write_atomically(self.best_path, lambda stream: stream.write(checkpoint))
            with self.path.open("a") as stream:
                line = {**result_to_json(result), "commit": self.commit, "world": self.world,
                        "policy_sha256": sha256_of(checkpoint) if checkpoint is not None else None}
                append_json(stream, line)
                os.fsync(stream.fileno())
        except BaseException:
            del self._results[result.step], self._worlds[result.step]
            raise
        return became_best


class Column(NamedTuple):
    """One column of a results table: a summary or metric key, its header, its number format."""

    key: str
    header: str
    format: str

    def sampled(self, key: str) -> Column:
        """The same score by sampled actions, stored under ``key``."""
        return Column(key, f"{self.header} sampled", self.format)


PAPER_COLUMNS: tuple[Column, ...] = (  # common.sim.metrics.SuiteSummary fields, in the paper's Table I order
    Column("success_rate", "SR %", "{:.0f}"),
    Column("driving_score", "DS %", "{:.1f}"),
    Column("route_completion", "RC %", "{:.1f}"),
    Column("infraction_penalty", "IP", "{:.2f}"),
    Column("collisions_others_per_km", "coll. others/km", "{:.2f}"),
    Column("collisions_pedestrian_per_km", "coll. ped./km", "{:.2f}"),
    Column("collisions_vehicle_per_km", "coll. veh./km", "{:.2f}"),
    Column("red_lights_per_km", "red light/km", "{:.2f}"),
    Column("agent_blocked_per_km", "blocked/km", "{:.2f}"),
)
"""The paper's Table I columns: every table of suite scores (planrl evaluate, planrl results, the README's
baselines, the ablation) prints these headers and formats."""
HEADLINE = ("driving_score", "route_completion")
"""The columns shown by sampled actions too, where a result has them."""
TOY_COLUMNS: tuple[Column, ...] = (Column("mean_return", "return", "{:.3f}"), Column("mean_length", "length", "{:.3f}"),
                                   Column("episodes", "episodes", "{:.3f}"))


def paper_columns(*keys: str) -> tuple[Column, ...]:
    """The paper's columns of ``keys``, in that order."""
    by_key = {column.key: column for column in PAPER_COLUMNS}
    return tuple(by_key[key] for key in keys)


def format_cell(metrics: dict, column: Column) -> str:
    """A metric, with its spread over repetitions where the result has one (``<name>/std``)."""
    if column.key not in metrics:
        return "-"
    spread = metrics.get(f"{column.key}/std")
    return column.format.format(metrics[column.key]) + (f"±{column.format.format(spread)}" if spread is not None else "")


def format_table(results: list[EvaluationResult], best_step: int | None = None) -> str:
    """A fixed-width table: step, version, suite, then the paper's columns present (or the toy ones)."""
    if not results:
        return "no results yet"
    present = {name for result in results for name in result.metrics}
    columns = [c for c in PAPER_COLUMNS if c.key in present] or [c for c in TOY_COLUMNS if c.key in present]
    # The evaluator's sampled-action scores (EvaluatorConfig.sampled) of the headline columns, beside them.
    headline = [c for c in columns if c.key in HEADLINE] or columns[:2]  # toy envs: return and length
    columns += [c.sampled(f"sampled/{c.key}") for c in headline if f"sampled/{c.key}" in present]
    header = ["step", "version", *[column.header for column in columns], "suite", ""]
    rows = [
        [
            str(r.step),
            str(r.version),
            *[format_cell(r.metrics, column) for column in columns],
            r.suite,
            "best" if r.step == best_step else "",
        ]
        for r in results
    ]
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(len(header))]
    return "\n".join("  ".join(cell.rjust(width) for cell, width in zip(row, widths)).rstrip() for row in [header, *rows])
