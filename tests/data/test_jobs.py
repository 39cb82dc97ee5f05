"""The collector's worker pool: a failing job is retried once, a dead worker does not stop the others."""

from __future__ import annotations

import pytest

from common.data.jobs import ignore_interrupts, run_jobs
from tests.data.flaky_jobs import work


@pytest.mark.slow
def test_failures_are_retried_once_and_reported(tmp_path):
    jobs = {f"{kind}_{value}": (kind, str(tmp_path), value)
            for kind, value in [("ok", 1), ("fail_once", 2), ("always_fail", 3), ("die_once", 4), ("ok", 5)]}
    outcomes = {}
    # One worker, so that the crash fails only its own attempt: with two, the attempt that happens to run
    # beside it fails too (as designed), and which one that is depends on timing.
    run_jobs(jobs, work, 1, lambda outcome: outcomes.setdefault(outcome.key, outcome), initializer=ignore_interrupts)

    assert set(outcomes) == set(jobs)
    assert outcomes["ok_1"].result == 2 and outcomes["ok_1"].attempts == 1 and outcomes["ok_1"].errors == ()
    assert outcomes["fail_once_2"].result == 4 and outcomes["fail_once_2"].attempts == 2
    assert "first attempt of 2 fails" in outcomes["fail_once_2"].errors[0]
    failed = outcomes["always_fail_3"]
    assert not failed.ok and failed.attempts == 2 and len(failed.errors) == 2
    assert "always fails" in failed.errors[-1]
    died = outcomes["die_once_4"]
    assert died.result == 8 and died.attempts == 2 and "worker process died" in died.errors[0]
    assert outcomes["ok_5"].result == 10 and outcomes["ok_5"].attempts == 1  # the next pool takes over


def test_workers_must_be_positive():
    with pytest.raises(ValueError, match="at least 1"):
        run_jobs({}, work, 0, print)
