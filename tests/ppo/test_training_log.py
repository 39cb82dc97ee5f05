"""The training log on a disk that refuses TensorBoard's files: training goes on with the CSV alone; a
row torn by a kill does not swallow the next."""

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


def test_a_row_torn_by_a_kill_does_not_swallow_the_next(tmp_path):
    log = TrainingLog(tmp_path)
    log.write(64, {"loss": 0.5})
    log.close()
    with (tmp_path / "progress.csv").open("a") as stream:
        stream.write("128,0.2")  # killed while writing the row
    log = TrainingLog(tmp_path)
    log.write(128, {"loss": 0.25})
    log.close()
    with (tmp_path / "progress.csv").open(newline="") as stream:
        assert [(row["step"], row["loss"]) for row in csv.DictReader(stream)] == [("64", "0.5"), ("128", "0.25")]
