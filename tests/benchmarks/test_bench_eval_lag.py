"""The evaluator-lag replay, on a run small enough to follow by hand."""

from __future__ import annotations

import pytest

from benchmarks.bench_eval_lag import replay


def test_a_queue_falls_behind_and_the_schedule_scores_the_newest():
    # Ten checkpoints of 100 steps, one a second; a score takes 3 s, so the evaluator sees every third.
    queue = replay("queue", 1000, 100, 1.0, 3.0, every=200)
    assert queue["scored_by_end"] == 3 and queue["behind_steps"] == 700
    assert queue["scored"] == 10 and queue["catch_up_h"] == pytest.approx(21 / 3600)

    # Step 100 lies closer than 200 to the untrained step 0: it scores 2, 5, 8, then the last.
    schedule = replay("schedule", 1000, 100, 1.0, 3.0, every=200)
    assert schedule["scored_by_end"] == 2 and schedule["behind_steps"] == 500
    assert schedule["scored"] == 4 and schedule["catch_up_h"] == pytest.approx(4 / 3600)
