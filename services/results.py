"""``planrl results``: ask the evaluator of a run for its results, from any machine, and print the table.

    planrl results --connect tcp/127.0.0.1:7447 --run default
    planrl results --connect tcp/router-host:7447 --best

Columns are the paper's (driving score, route completion, infraction penalty, collisions and infractions
per km) where the evaluation suite reports them, else the toy envs' mean return and episode length
(``common.results.format_table``, which ``planrl up`` and ``planrl serial`` print too).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import zenoh

from common.config import ConfigError
from common.results import format_table, result_to_json, score_of
from common.wire import keys
from common.wire.codec import decode
from common.wire.schema import EvaluationResult, Heartbeat, WireError
from common.wire.session import WireConfig, open_session, query


def query_results(session: zenoh.Session, run: str, selector: str = "", timeout: float = 10.0) -> list[EvaluationResult]:
    """The evaluator's answer to ``results?<selector>``, sorted by step; replies that do not decode are skipped."""
    key = keys.results_query(run) + (f"?{selector}" if selector else "")
    payloads, errors = query(session, key, timeout)
    for error in errors:
        print(f"planrl results: evaluator error: {error}", file=sys.stderr)
    results = []
    for payload in payloads:
        try:
            results.append(decode(payload, EvaluationResult))
        except WireError as error:
            print(f"planrl results: skipped a reply: {error}", file=sys.stderr)
    return sorted(results, key=lambda r: r.step)


def wait_for_evaluator(session: zenoh.Session, run: str, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if any(reply.ok for reply in session.liveliness().get(keys.alive_all(run, "evaluator"), timeout=1.0)):
            return True
        time.sleep(0.1)
    return False


def scoring_lines(session: zenoh.Session, run: str, listen_s: float = 2.5) -> list[str]:
    """What each evaluator is scoring now, from its heartbeats: 'evaluator X: step S (mode), 12 of 24
    routes'. Evaluators beat every second while they score."""
    beats: dict[str, Heartbeat] = {}

    def on_sample(sample: zenoh.Sample) -> None:
        try:
            beat = decode(sample.payload.to_bytes(), Heartbeat)
        except WireError:
            return
        beats[beat.instance] = beat

    subscriber = session.declare_subscriber(keys.service_heartbeats(run, "evaluator"), on_sample)
    try:
        time.sleep(listen_s)
    finally:
        subscriber.undeclare()
    lines = []
    for instance, beat in sorted(beats.items()):
        status = beat.status
        if status.get("idle") or "scoring_step" not in status:
            lines.append(f"evaluator {instance}: idle, {status.get('evaluated', 0)} checkpoints scored")
            continue
        total = int(status.get("routes_total", 0))
        done = f", {status.get('routes_done', 0)} of {total} routes" if total else ""
        lines.append(f"evaluator {instance}: scoring step {status['scoring_step']} ({status.get('acting', 'mode')}){done}")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="planrl results", description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", default="default", help="run name (default: default)")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT",
                        help="router or evaluator endpoint (repeatable; default tcp/127.0.0.1:7447)")
    choice = parser.add_mutually_exclusive_group()
    choice.add_argument("--best", action="store_true", help="only the best checkpoint within the step budget")
    choice.add_argument("--step", type=int, help="only the checkpoint of this env step")
    parser.add_argument("--json", action="store_true", help="print JSON lines instead of the table")
    parser.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the evaluator (default 10)")
    args = parser.parse_args(argv)
    try:
        config = WireConfig(run=args.run, mode="client", connect=tuple(args.connect or ["tcp/127.0.0.1:7447"]),
                            client_wait_s=args.timeout)
    except ConfigError as error:
        print(f"planrl results: {error}", file=sys.stderr)
        return 2
    try:
        session = open_session(config)
    except zenoh.ZError as error:
        print(f"planrl results: nothing to ask at {', '.join(config.connect)} within {args.timeout} s "
              f"(is the run's router up?): {error}", file=sys.stderr)
        return 1
    with session:
        if not wait_for_evaluator(session, args.run, args.timeout):
            print(f"planrl results: no evaluator of run {args.run!r} answered within {args.timeout} s "
                  f"(endpoints {', '.join(config.connect)})", file=sys.stderr)
            return 1
        selector = "best" if args.best else (f"step={args.step}" if args.step is not None else "")
        results = query_results(session, args.run, selector, args.timeout)
        best = query_results(session, args.run, "best", args.timeout)
        scoring = [] if args.json else scoring_lines(session, args.run)
    if args.json:
        for result in results:
            print(json.dumps(result_to_json(result)))
    else:
        print(format_table(results, best[0].step if best else None))
        if best:
            print(f"\nbest within the budget: step {best[0].step} (score {score_of(best[0]):.3f}), {best[0].checkpoint}")
        if scoring:
            print("\n" + "\n".join(scoring))
    return 0


if __name__ == "__main__":
    sys.exit(main())
