"""How far behind the learner the evaluator is at the end of a run, replayed on a simulated clock.

    python -m benchmarks.bench_eval_lag
    python -m benchmarks.bench_eval_lag --update-minutes 6 10 --score-minutes 15 62 --every 100000

A 10M-step run of the paper preset writes a checkpoint per 12288-sample update, 813 of them; no
machine here runs one, so the run is replayed: checkpoint k is announced at k × the update time, and
the evaluator takes the score time for every checkpoint it scores. "queue" is the evaluator before its
schedule (every checkpoint, oldest first); "schedule" is today's (``common.evaluator.schedule.Pending``,
the real class, with ``--every``). Defaults: Roach's 6 and 10 minutes per update
(``shared/notes/roach_facts.md``), and the scripted expert's wall time on the 76 Leaderboard routes on
this 2-core machine (15 min in plan mode with 2 env processes, 62 min in control mode with 1, when
the README's baselines were measured). Printed per case: checkpoints scored by the learner's end, how far the newest of
them lies behind the learner's last checkpoint, and how long after the learner's end the evaluator has
nothing left to do.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from common.ppo.update import PRESETS
from common.results import ResultStore
from common.run_config import Evaluation
from common.wire.codec import encode
from common.wire.schema import CheckpointAnnouncement, EvaluationResult
from common.evaluator.schedule import Pending


class Queue:
    """The evaluator before its schedule: every announced checkpoint, oldest first."""

    def __init__(self) -> None:
        self.waiting: list[CheckpointAnnouncement] = []

    def offer(self, announcement: CheckpointAnnouncement) -> None:
        self.waiting.append(announcement)

    def next(self, done: ResultStore, every: int) -> CheckpointAnnouncement | None:
        return self.waiting.pop(0) if self.waiting else None


class Schedule:
    """Today's evaluator: the real ``Pending`` behind the same two calls."""

    def __init__(self, folder: Path) -> None:
        self.pending = Pending(folder)

    def offer(self, announcement: CheckpointAnnouncement) -> None:
        self.pending.offer("learner", encode(announcement))

    def next(self, done: ResultStore, every: int) -> CheckpointAnnouncement | None:
        return self.pending.next(done, every)


def replay(order: str, steps: int, per_update: int, update_s: float, score_s: float, every: int) -> dict:
    updates = steps // per_update
    end = updates * update_s
    with tempfile.TemporaryDirectory() as folder:
        folder = Path(folder)
        store = ResultStore(folder / "evaluation", steps)
        waiting = Queue() if order == "queue" else Schedule(folder)
        clock, announced, scored_by_end = 0.0, 0, None
        while True:
            while announced < updates and (announced + 1) * update_s <= clock:
                announced += 1
                waiting.offer(CheckpointAnnouncement(step=announced * per_update, version=announced,
                                                     path=str(folder / f"checkpoint_{announced:09d}.pt"),
                                                     created=announced * update_s))
            chosen = waiting.next(store, every)
            if chosen is None:
                if announced == updates:
                    break
                clock = (announced + 1) * update_s  # idle until the next checkpoint
                continue
            if scored_by_end is None and clock + score_s > end:
                scored_by_end = store.all()  # the learner ends while this one is being scored
            clock += score_s
            store.add(EvaluationResult(step=chosen.step, version=chosen.version, checkpoint=chosen.path,
                                       suite="replay", metrics={"driving_score": 0.0}))
        if scored_by_end is None:
            scored_by_end = store.all()
        newest = max((result.step for result in scored_by_end), default=0)
        return {"scored_by_end": len(scored_by_end), "checkpoints": updates, "scored": len(store),
                "behind_steps": updates * per_update - newest, "behind_checkpoints": updates - newest // per_update,
                "catch_up_h": max(0.0, clock - end) / 3600}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_eval_lag", description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=10_000_000, help="the run's env-step budget (default 10M)")
    parser.add_argument("--samples-per-update", type=int, default=PRESETS["paper"].samples_per_update,
                        help="env steps per checkpoint (default: the paper preset's)")
    parser.add_argument("--update-minutes", type=float, nargs="+", default=[6.0, 10.0])
    parser.add_argument("--score-minutes", type=float, nargs="+", default=[15.0, 62.0],
                        help="time to score one checkpoint on the evaluation suite")
    parser.add_argument("--every", type=int, default=Evaluation().every,
                        help="the schedule's eval_every in env steps (default: planrl up's)")
    args = parser.parse_args(argv)
    if min(args.steps, args.samples_per_update, args.every) < 1 or min(args.update_minutes + args.score_minutes) <= 0:
        parser.error("every figure must be positive")
    print(f"{args.steps:,} env steps, a checkpoint per {args.samples_per_update} samples, "
          f"schedule every {args.every:,}")
    print("| min per update | min per score | evaluator | scored by the end | newest scored, behind by | "
          "done after the end |")
    print("|---|---|---|---|---|---|")
    for update_minutes in args.update_minutes:
        for score_minutes in args.score_minutes:
            for order in ("queue", "schedule"):
                row = replay(order, args.steps, args.samples_per_update, update_minutes * 60, score_minutes * 60,
                             args.every)
                print(f"| {update_minutes:g} | {score_minutes:g} | {order} | {row['scored_by_end']} of "
                      f"{row['checkpoints']} | {row['behind_steps']:,} steps ({row['behind_checkpoints']} checkpoints) "
                      f"| {row['catch_up_h']:.1f} h ({row['scored']} scored) |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
