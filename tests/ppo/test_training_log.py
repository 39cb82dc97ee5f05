"""The training log on a disk that refuses TensorBoard's files: training goes on with the CSV alone."""

from __future__ import annotations

import csv
import logging

from common.ppo.training_log import TrainingLog


def test_tensorboard_that_cannot_start_leaves_the_csv_and_a_clean_close(tmp_path, caplog):
    (tmp_path / "tensorboard").write_text("a file where its folder would go")
    with caplog.at_level(logging.ERROR, "planrl.training_log"):
        log = TrainingLog(tmp_path)
        log.write(64, {"loss": 0.5})
        log.write(128, {"loss": 0.25})
        log.close()
    with (tmp_path / "progress.csv").open(newline="") as stream:
        assert [row["step"] for row in csv.DictReader(stream)] == ["64", "128"]
    said = [record.getMessage() for record in caplog.records]
    assert len(said) == 1 and "TensorBoard files in" in said[0] and "not started" in said[0], said
