"""``planrl evaluator``: scores announced checkpoints on a schedule, stores the results, answers queries.

    planrl evaluator --connect tcp/127.0.0.1:7447 --set results_dir=runs/try1/evaluation --set episodes=20

It learns about checkpoints from the learner's announcements (``planrl/<run>/checkpoint/<step>``) and,
at start and every ``rescan_seconds``, from the learner's ``checkpoints`` queryable, so nothing written
while it was down is missed. Checkpoints not yet in the results file are scored (common/evaluation.py) on a
schedule, not in order: the newest first whenever it is ``eval_every`` env steps past the newest scored
one, then the widest gaps; each result is appended durably, and a restart re-evaluates nothing. The best checkpoint within
``step_budget`` env steps is written to ``<results_dir>/best.pt``. Queries on ``planrl/<run>/results``:
no parameters: every result; ``?step=<n>``: that checkpoint's; ``?best``: the best one, naming best.pt
(the learner prunes its own file a few versions later).

An announcement is a claim from the network, which may be shared: the evaluator opens only a
``checkpoint_<n>.pt`` file directly inside its run's checkpoint folder (common/evaluator/schedule.py);
anything else is rejected and counted.

Route suites can be shared: helper evaluators (``role="helper"``) drive routes of the checkpoint this one
is scoring, claimed over zenoh, and send their records back (common/evaluator/book.py keeps the lead's
book, services/evaluator/sharing.py the wire). The scoring is common/evaluator/scoring.py; this module
only starts the lead's loop (services/evaluator/lead.py) or a helper's.
"""

from __future__ import annotations

import logging
import os
import sys

import torch
import zenoh

from common.evaluator.schedule import checkpoint_inside
from common.evaluator.scoring import Scorer
from common.results import ResultStore
from common.stop import Interrupted
from common.wire import keys
from common.wire.session import open_session
from services.evaluator.config import EvaluatorConfig
from services.evaluator.lead import Lead
from services.evaluator.sharing import run_helper
from services.lifecycle import Heartbeats, StopSignal, service_main

log = logging.getLogger("planrl.evaluator")


def run_evaluator(config: EvaluatorConfig, stop: StopSignal) -> int:
    if config.niceness:
        os.nice(config.niceness)  # before the env processes start, so they inherit it
    torch.set_num_threads(config.torch_threads)
    run = config.wire.run
    scorer = Scorer(config.env.id, config.env.settings, stop, suite=config.suite, episodes=config.episodes,
                    num_envs=config.num_envs, seed=config.seed, repetitions=config.repetitions,
                    sampled=config.sampled, in_process=config.in_process, lead=config.evaluator_id,
                    claim_timeout_s=config.claim_timeout_s)
    store = ResultStore(config.results_dir, config.step_budget, scorer.suite)
    with open_session(config.wire) as session:
        token = session.liveliness().declare_token(keys.alive(run, "evaluator", config.evaluator_id))
        heartbeats = Heartbeats(session, run, "evaluator", config.evaluator_id)
        try:
            if config.role == "lead":
                Lead(config, session, scorer, store, stop, heartbeats).loop()
            else:
                help_lead(config, session, scorer, stop, heartbeats)
        finally:
            token.undeclare()
            scorer.close()
    if config.role == "lead":
        log.info("evaluator stopped (%s) with %d results", stop.reason or "done", len(store))
    else:
        log.info("evaluator %s stopped (%s)", config.evaluator_id, stop.reason or "done")
    return 0


def help_lead(config: EvaluatorConfig, session: zenoh.Session, scorer: Scorer, stop: StopSignal,
              heartbeats: Heartbeats) -> None:
    """A helper's life: drive routes the lead hands out until stopped."""
    log.info("evaluator %s helps the lead of run %s with %d env processes", config.evaluator_id, config.wire.run,
             config.num_envs)
    try:
        with stop.interrupting():
            run_helper(session, config.wire.run, config.evaluator_id, scorer.suite, scorer.pool, scorer.entries,
                       scorer.spaces, lambda path: checkpoint_inside(path, config.checkpoint_folder), stop,
                       heartbeats)
    except Interrupted:
        pass


def main(argv: list[str] | None = None) -> int:
    return service_main("planrl evaluator", __doc__, EvaluatorConfig, run_evaluator, argv)


if __name__ == "__main__":
    sys.exit(main())
