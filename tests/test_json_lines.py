"""The append-only JSON-lines files keep what is written after a line torn by a kill.

Without the cut, the first line appended after a torn one is glued to it, and both are lost at the next
start: each start after a kill loses another line.
"""

from __future__ import annotations

import json
from pathlib import Path

from common.json_lines import complete_lines, cut_torn_line
from common.results import ResultStore
from common.sim.metrics import RouteRecord, RouteRecorder
from common.wire.schema import CheckpointAnnouncement, EvaluationResult
from services.evaluate import DriveLog
from services.learner.checkpoints import CheckpointIndex

TORN = '{"step": 7, "half of a li'


def tear(path: Path) -> None:
    with path.open("a") as stream:
        stream.write(TORN)


def test_a_torn_line_is_not_read_and_is_cut_only_by_its_writer(tmp_path):
    path = tmp_path / "log.jsonl"
    assert complete_lines(path) == []
    path.write_text('{"a": 1}\n{"b": 2}\n' + TORN)
    assert complete_lines(path) == [(1, '{"a": 1}'), (2, '{"b": 2}')]
    assert path.read_text().endswith(TORN), "reading leaves the file alone"
    assert cut_torn_line(path) == [(1, '{"a": 1}'), (2, '{"b": 2}')], "the writer gets the lines it keeps"
    assert path.read_text() == '{"a": 1}\n{"b": 2}\n'
    cut_torn_line(path)
    assert path.read_text() == '{"a": 1}\n{"b": 2}\n'


def result(step: int) -> EvaluationResult:
    return EvaluationResult(step, step // 100, "/nowhere.pt", "toy", {"mean_return": 1.0}, ({"episode": 0},), 1.0)


def test_results_written_after_a_torn_line_survive_the_next_start(tmp_path):
    store = ResultStore(tmp_path, step_budget=1000)
    store.add(result(100))
    tear(store.path)
    ResultStore(tmp_path, step_budget=1000).add(result(200))
    assert [r.step for r in ResultStore(tmp_path, step_budget=1000).all()] == [100, 200]


def test_announcements_written_after_a_torn_line_survive_the_next_start(tmp_path):
    def announcement(step: int) -> CheckpointAnnouncement:
        return CheckpointAnnouncement(step, step // 100, str(tmp_path / f"checkpoint_{step:09d}.pt"), 1.0)

    index = CheckpointIndex(tmp_path)
    index.add(announcement(100))
    tear(index.path)
    CheckpointIndex(tmp_path).add(announcement(200))
    assert [json.loads(line)["step"] for _, line in complete_lines(index.path)] == [100, 200]
    assert sorted(CheckpointIndex(tmp_path)._announcements) == [100, 200]


def test_drives_logged_after_a_torn_line_survive_the_next_resume(tmp_path):
    def record(index: int) -> RouteRecord:
        return RouteRecorder(f"r{index}", "grid_small", 100.0, route_index=index).record()

    out, identity = tmp_path / "report.json", {"suite": "s", "seed": 0}
    log = DriveLog.open(out, identity)
    log.add(record(0))
    log.close()
    tear(log.path)
    log = DriveLog.open(out, identity)
    log.add(record(1))
    log.close()
    log = DriveLog.open(out, identity)
    log.close()
    assert [r.route_index for r in log.driven([0, 1, 2], 1)] == [0, 1]


def test_a_file_of_something_else_is_refused_untouched(tmp_path):
    partial = tmp_path / "report.json.partial"
    partial.write_text("notes without a newline")
    try:
        DriveLog.open(tmp_path / "report.json", {"suite": "s"})
    except ValueError as error:
        assert "is not an interrupted evaluation's drives" in str(error)
    else:
        raise AssertionError("a file of something else was taken for drives")
    assert partial.read_text() == "notes without a newline"
