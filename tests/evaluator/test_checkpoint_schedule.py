"""Which announced checkpoint the evaluator scores next."""

from __future__ import annotations

from common.evaluator.schedule import Pending
from common.results import ResultStore
from common.wire.codec import encode
from common.wire.schema import CheckpointAnnouncement, EvaluationResult


def result(step: int, score: float) -> EvaluationResult:
    return EvaluationResult(step, step // 100, "/nowhere.pt", "toy", {"mean_return": score}, ({"episode": 0},), 1.0)


def test_the_schedule_scores_the_newest_first_then_fills_the_widest_gaps(tmp_path):
    folder = tmp_path / "checkpoints"
    folder.mkdir()
    pending, store = Pending(folder), ResultStore(tmp_path / "evaluation", step_budget=10_000)

    def announce(*steps: int) -> None:
        for step in steps:
            pending.offer("test", encode(CheckpointAnnouncement(step, step // 100, str(folder / f"checkpoint_{step:09d}.pt"), 1.0)))

    def scored_in_order(every: int) -> list[int]:
        order = []
        while (announcement := pending.next(store, every)) is not None:
            store.add(result(announcement.step, 1.0))
            order.append(announcement.step)
        return order

    announce(0, 100, 200)
    assert scored_in_order(300) == []  # the untrained step 0 counts as scored: nothing is 300 past it yet
    announce(*range(0, 1100, 100))
    # the newest first; then the farthest from every scored one and from step 0 (ties: the later); the
    # rest lie within 300 of one
    assert scored_in_order(300) == [1000, 500]
    announce(1100, 1200, 1500)  # the learner went on: 1100 and 1200 are too close to 1000 or 1500
    assert scored_in_order(300) == [1500]
    announce(0, 1600)
    assert scored_in_order(0) == [1600, 0]  # every 0: all of them, the untrained one too


def test_the_checkpoint_that_reaches_the_budget_is_scored_however_close_to_a_scored_one(tmp_path):
    folder = tmp_path / "checkpoints"
    folder.mkdir()
    pending, store = Pending(folder), ResultStore(tmp_path / "evaluation", step_budget=10_000)
    store.add(result(2560, 1.0))
    for step in (2600, 3010):
        pending.offer("test", encode(CheckpointAnnouncement(step, step // 100, str(folder / f"checkpoint_{step:09d}.pt"), 1.0)))
    assert pending.next(store, 500, last_step=3500) is None  # 2600 and 3010 lie within 500 of 2560
    pending.offer("test", encode(CheckpointAnnouncement(3510, 35, str(folder / "checkpoint_000003510.pt"), 1.0)))
    assert pending.next(store, 1000, last_step=3500).step == 3510  # the last: past the budget
    assert pending.next(store, 1000, last_step=3500) is None
