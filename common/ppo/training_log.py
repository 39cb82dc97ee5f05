"""Per-update training metrics to TensorBoard and to a CSV file that any tool can read.

The CSV (``progress.csv``) has one row per update and one column per metric, ``step`` first; a metric
that first appears later (e.g. the first finished episode) widens the file, earlier rows leave it empty.
Opening an existing directory appends, so a resumed run continues the same files.

A full or read-only disk never stops training here: TensorBoard's writer is dropped at its first failure
(creating, writing or closing it), said once in the log, and the CSV write raises the OSError for the
caller to report.
"""

from __future__ import annotations

import csv
import logging
import math
import threading
from collections.abc import Mapping
from pathlib import Path

from torch.utils.tensorboard import SummaryWriter

from common.json_lines import cut_torn_line

CSV_NAME = "progress.csv"

log = logging.getLogger("planrl.training_log")

def _quiet_tensorboard_threads() -> None:
    """TensorBoard writes from a thread of its own, which dies with a traceback on a full disk; the same
    error reaches TrainingLog at its next write or close, where it is said once in a line. Other threads'
    errors go to the hook there was before."""
    previous = threading.excepthook
    if getattr(previous, "quiets_tensorboard", False):
        return

    def hook(args: threading.ExceptHookArgs) -> None:
        if not (isinstance(args.exc_value, OSError) and type(args.thread).__name__ == "_AsyncWriterThread"):
            previous(args)

    hook.quiets_tensorboard = True  # type: ignore[attr-defined]
    threading.excepthook = hook


class TrainingLog:
    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.csv_path = self.directory / CSV_NAME
        self._columns: list[str] = ["step"]
        cut_torn_line(self.csv_path)  # a row torn by a kill would swallow the next one
        if self.csv_path.exists():
            with self.csv_path.open(newline="") as stream:
                header = next(csv.reader(stream), None)
            if header:
                self._columns = header
        self._writer: SummaryWriter | None = None
        _quiet_tensorboard_threads()
        try:
            self._writer = SummaryWriter(log_dir=str(self.directory / "tensorboard"))
        except OSError as error:
            self._tensorboard_failed("started", error)

    def _tensorboard_failed(self, doing: str, error: OSError) -> None:
        log.error("TensorBoard files in %s not %s (%s): metrics go to %s only", self.directory / "tensorboard",
                  doing, error.strerror or error, self.csv_path)
        self._writer = None

    def write(self, step: int, metrics: Mapping[str, float]) -> None:
        """Log one update's metrics at env step ``step``; OSError when the CSV row cannot be written."""
        if self._writer is not None:
            try:
                for name, value in metrics.items():
                    if math.isfinite(value):
                        self._writer.add_scalar(name, value, step)
                self._writer.flush()
            except OSError as error:
                self._tensorboard_failed("written", error)
        new = [name for name in metrics if name not in self._columns]
        if new:
            self._widen(new)
        row = {"step": step, **{name: f"{value:.6g}" for name, value in metrics.items()}}
        with self.csv_path.open("a", newline="") as stream:
            writer = csv.DictWriter(stream, fieldnames=self._columns)
            if stream.tell() == 0:
                writer.writeheader()
            writer.writerow(row)

    def _widen(self, new_columns: list[str]) -> None:
        rows = []
        if self.csv_path.exists():
            with self.csv_path.open(newline="") as stream:
                rows = list(csv.DictReader(stream))
        self._columns = self._columns + new_columns
        temporary = self.csv_path.with_suffix(".tmp")
        with temporary.open("w", newline="") as stream:
            writer = csv.DictWriter(stream, fieldnames=self._columns, restval="")
            writer.writeheader()
            writer.writerows(rows)
        temporary.replace(self.csv_path)

    def close(self) -> None:
        if self._writer is not None:
            try:
                self._writer.close()
            except OSError as error:  # a full disk must not turn a clean stop into a crash
                self._tensorboard_failed("closed", error)

    def __enter__(self) -> TrainingLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
