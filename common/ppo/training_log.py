"""Per-update training metrics to TensorBoard and to a CSV file that any tool can read.

The CSV (``progress.csv``) has one row per update and one column per metric, ``step`` first; a metric
that first appears later (e.g. the first finished episode) widens the file, earlier rows leave it empty.
Opening an existing directory appends, so a resumed run continues the same files.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from pathlib import Path

from torch.utils.tensorboard import SummaryWriter

CSV_NAME = "progress.csv"


class TrainingLog:
    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.csv_path = self.directory / CSV_NAME
        self._columns: list[str] = ["step"]
        if self.csv_path.exists():
            with self.csv_path.open(newline="") as stream:
                header = next(csv.reader(stream), None)
            if header:
                self._columns = header
        self._writer = SummaryWriter(log_dir=str(self.directory / "tensorboard"))

    def write(self, step: int, metrics: Mapping[str, float]) -> None:
        """Log one update's metrics at env step ``step``."""
        for name, value in metrics.items():
            if math.isfinite(value):
                self._writer.add_scalar(name, value, step)
        new = [name for name in metrics if name not in self._columns]
        if new:
            self._widen(new)
        row = {"step": step, **{name: f"{value:.6g}" for name, value in metrics.items()}}
        with self.csv_path.open("a", newline="") as stream:
            writer = csv.DictWriter(stream, fieldnames=self._columns)
            if stream.tell() == 0:
                writer.writeheader()
            writer.writerow(row)
        self._writer.flush()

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
        self._writer.close()

    def __enter__(self) -> TrainingLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
