"""planrl evaluate: score a driver on a route suite and print the paper's table (Table I columns).

    planrl evaluate --policy scripted --suite nocrash_dense_Town02 --out results/autopilot_t02.json
    planrl evaluate --policy runs/up/evaluation/best.pt --suite leaderboard_testing --envs 2
    planrl evaluate --policy scripted --suite procedural_smoke --routes 0,2 --action-mode control
    planrl evaluate --policy models/planrl-compact.pt --suite nocrash_dense_Town01 --repetitions 3
    planrl evaluate --list-suites

``--policy`` is a checkpoint file (acting with its Beta mode; the env's action mode, feasibility check
and rule brake follow the run's saved settings) or ``scripted``, the privileged rule-based driver
(``--action-mode``, ``--rule-brake``, ``--no-feasibility`` choose its env). Routes are spread over
``--envs`` processes, each with its own env and driver. A route that cannot be planned scores zero and
is listed; the exit status is 0 whenever the suite ran, 2 for bad input. ``--repetitions N`` drives each
route N times with other traffic seeds and prints each column as mean ± std over the repetitions. The
``--out`` file holds one record per route and repetition, the commit the code ran on, the world's
revision (``common.env_id.WORLD_REVISION``) and the policy file's sha256. Beside it, ``OUT.partial``
gets each drive as it finishes: the same command run again after an interruption drives only what is
left (``DriveLog``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from common.env_id import DEFAULT_ENV_ID
from common.json_lines import append_json, complete_lines, cut_torn_line
from common.results import PAPER_COLUMNS
from services.drivers import (
    CARLA_DIR_VARIABLE,
    DriverError,
    add_driver_options,
    carla_dir,
    driver_env,
    is_carla_suite,
    parse_routes,
)

if TYPE_CHECKING:
    from common.sim.metrics import RouteRecord


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="planrl evaluate", description=__doc__.split("\n")[0])
    parser.add_argument("--policy", default="scripted", help="a checkpoint file, or 'scripted' (default)")
    parser.add_argument("--suite", help="route suite name (see --list-suites) or a suite .toml file")
    parser.add_argument("--list-suites", action="store_true", help="list the suites and exit")
    parser.add_argument("--routes", help="route indices to drive, e.g. 0,3,7 or 0-4 (default: all)")
    parser.add_argument("--envs", type=int, default=1, help="env processes driving routes in parallel")
    parser.add_argument("--seed", type=int, default=0, help="route r is reset with seed SEED + r (PlanRL suites fix each route's "
                                                            "traffic seed themselves, so it changes nothing there)")
    parser.add_argument("--repetitions", type=int, default=1,
                        help="drive each route this many times, each with other traffic seeds (default 1)")
    parser.add_argument("--carla-dir", help=f"CARLA maps and routes (default ${CARLA_DIR_VARIABLE}, else "
                                            "../shared/carla beside the checkout)")
    add_driver_options(parser)
    parser.add_argument("--out", type=Path, help="JSON file for the summary and one record per route")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def _driver(args: argparse.Namespace, base_env: dict[str, Any]) -> tuple[Any, str, dict[str, Any], str]:
    """(driver for evaluate_suite, env id, env kwargs, a line saying who drives how)."""
    if args.policy == "scripted":
        if args.sample:
            raise DriverError("--sample is for a checkpoint; the scripted driver has no distribution to sample")
        env = {**base_env, **driver_env(args, None)}
        return "scripted", DEFAULT_ENV_ID, env, f"scripted driver, {_env_line(env)}"
    from services.drivers import load_checkpoint_policy, read_checkpoint

    checkpoint = read_checkpoint(args.policy)
    if checkpoint.env_id != DEFAULT_ENV_ID:
        raise DriverError(f"{args.policy} was trained on env {checkpoint.env_id}; evaluate scores "
                          f"{DEFAULT_ENV_ID} route suites")
    env = {**checkpoint.env, **base_env, **driver_env(args, checkpoint.env, args.policy)}
    from common.ppo.vector_env import EnvFactory

    try:
        probe = EnvFactory(DEFAULT_ENV_ID, env)()
    except ValueError as error:
        raise DriverError(f"{args.policy}: its saved env settings do not build an env: {error}") from None
    try:
        policy = load_checkpoint_policy(checkpoint, probe.observation_space, probe.action_space)
    finally:
        probe.close()
    acting = "sampled actions" if args.sample else "the distribution's mode"
    return policy, DEFAULT_ENV_ID, env, f"checkpoint {args.policy} ({acting}), {_env_line(env)}"


def _env_line(env: dict[str, Any]) -> str:
    mode = env.get("action_mode", "plan")
    extras = [] if mode == "control" or env.get("feasibility_check", True) else ["no feasibility check"]
    extras += ["rule brake"] if env.get("rule_brake") else []
    return f"{mode} mode" + "".join(f", {extra}" for extra in extras)


def table(summary: dict[str, float]) -> str:
    """The paper's Table I columns as a two-line text table, then the failure categories."""
    headers = [column.header for column in PAPER_COLUMNS]
    values = [fmt.format(summary[key]) + (f" ± {fmt.format(summary[key + '/std'])}" if key + "/std" in summary else "")
              for key, _, fmt in PAPER_COLUMNS]
    widths = [max(len(h), len(v)) for h, v in zip(headers, values)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(headers, widths)),
             "  ".join(v.rjust(w) for v, w in zip(values, widths))]
    for prefix, title in (("ended/", "ended by"), ("infractions/", "infractions")):
        counts = [f"{key.removeprefix(prefix)} {int(value)}" for key, value in summary.items()
                  if key.startswith(prefix) and value]
        lines.append(f"{title}: {', '.join(counts) or 'none'}")
    repetitions = int(summary.get("repetitions", 1))
    drives = f"{int(summary['routes']) // repetitions} routes × {repetitions} repetitions, mean ± std over " \
        "repetitions" if repetitions > 1 else f"{int(summary['routes'])} routes"
    lines.append(f"{drives}, {summary['km_driven']:.2f} km driven")
    return "\n".join(lines)


def _route_line(record: RouteRecord) -> str:
    name = record.route_id + (f" (repetition {record.repetition})" if record.repetition else "")
    if record.failure:
        return f"  {name}: not driven ({record.failure})"
    infractions = record.infractions
    shown = [f"{i.kind} at ({i.x:.0f}, {i.y:.0f}) t {i.time:.0f} s"
             + ("" if i.speed is None else f" {i.speed:.1f} m/s") for i in infractions[:3]]
    more = f" and {len(infractions) - 3} more" if len(infractions) > 3 else ""
    return (f"  {name}: RC {record.route_completion:.0f} %, DS {record.driving_score:.0f}, "
            f"ended by {record.ended_by or 'nothing'}" + (f"; {'; '.join(shown)}{more}" if shown else ""))


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    data_dir = carla_dir(args.carla_dir)
    from common.sim.suites import load_suite, suite_names
    from common.sim.sumo.towns import TownError

    if args.list_suites:
        print("\n".join(suite_names(data_dir)))
        if not data_dir.is_dir():
            print(f"(CARLA suites need the CARLA data folder; not found at {data_dir})", file=sys.stderr)
        return 0
    if not args.suite:
        print("planrl evaluate: give --suite NAME (see --list-suites)", file=sys.stderr)
        return 2
    for flag, value in (("--envs", args.envs), ("--repetitions", args.repetitions)):
        if value < 1:
            print(f"planrl evaluate: {flag} must be at least 1, got {value}", file=sys.stderr)
            return 2
    if is_carla_suite(args.suite) and not data_dir.is_dir():
        print(f"planrl evaluate: suite {args.suite} needs the CARLA data folder (maps and routes), not found at "
              f"{data_dir}; give --carla-dir DIR or set ${CARLA_DIR_VARIABLE}", file=sys.stderr)
        return 2
    base_env: dict[str, Any] = {"mode": "eval", "suite": args.suite}
    if is_carla_suite(args.suite):
        base_env["carla_dir"] = str(data_dir)
    try:
        suite = load_suite(args.suite, data_dir if is_carla_suite(args.suite) else None)
        routes = parse_routes(args.routes, len(suite.entries))
        driver, env_id, env, who = _driver(args, base_env)
        log = None if args.out is None else DriveLog.open(args.out, _identity(args, env))
    except (ValueError, OSError, TownError) as error:  # DriverError, ConfigError, unknown suites: ValueErrors
        print(f"planrl evaluate: {error}", file=sys.stderr)
        return 2
    times = f" × {args.repetitions} repetitions" if args.repetitions > 1 else ""
    print(f"{args.suite}: {len(routes)} of {len(suite.entries)} routes{times}, {who}, {args.envs} env process(es)",
          file=sys.stderr)
    driven = [] if log is None else log.driven(routes, args.repetitions)
    if driven:
        print(f"resuming: {len(driven)} drives found in {log.path}", file=sys.stderr)
    try:
        summary, records, seconds = _run(driver, env_id, env, routes, args, driven, log)
    except RuntimeError as error:  # a bug in a worker (routes that cannot be driven are records, not errors)
        print(f"planrl evaluate: {error}", file=sys.stderr)
        return 1
    finally:
        if log is not None:
            log.close()
    print(f"\n{args.suite}  ({who})")
    print(table(summary))
    unsuccessful = [record for record in records if not record.success]
    if unsuccessful:
        print("routes not passed:")
        print("\n".join(_route_line(record) for record in unsuccessful))
    print(f"wall time {seconds:.0f} s")
    if log is not None:
        _write(args, log.identity, who, summary, records, seconds, len(driven))
        log.path.unlink()
        print(f"wrote {args.out}")
    return 0


def _run(driver: Any, env_id: str, env: dict[str, Any], routes: list[int], args: argparse.Namespace,
         driven: list[RouteRecord], log: DriveLog | None) -> tuple[dict[str, float], list[RouteRecord], float]:
    from tqdm import tqdm

    from common.evaluation import evaluate_suite

    started = time.monotonic()
    scores = [record.driving_score for record in driven]
    with tqdm(total=len(routes) * args.repetitions, initial=len(driven), unit="route", desc=Path(args.suite).stem,
              disable=args.no_progress, dynamic_ncols=True, file=sys.stderr) as bar:
        def done(record: RouteRecord) -> None:
            if log is not None:
                log.add(record)
            scores.append(record.driving_score)
            bar.set_postfix_str(f"DS {sum(scores) / len(scores):.1f}", refresh=False)
            bar.update(1)

        summary, records = evaluate_suite(driver, env_id, env, args.envs, args.seed, routes, on_record=done,
                                          sample=args.sample, repetitions=args.repetitions, driven=driven)
    return summary, records, time.monotonic() - started


def _identity(args: argparse.Namespace, env: dict[str, Any]) -> dict[str, Any]:
    """What makes two calls the same evaluation, so that one may go on with the other's drives."""
    from common.env_id import WORLD_REVISION
    from common.results import code_commit, sha256_of

    return {"suite": args.suite, "policy_sha256": None if args.policy == "scripted" else sha256_of(args.policy),
            "sample": args.sample, "seed": args.seed, "env": env, "commit": code_commit(), "world": WORLD_REVISION}


class DriveLog:
    """``OUT.partial``: a line naming the evaluation (``_identity``), then one record per finished drive,
    each written through at once, so that a killed evaluation loses at most the routes it was driving.
    Opened by a later call of the same evaluation, it hands back those drives; opened by another, it is
    refused rather than mixed in."""

    def __init__(self, path: Path, identity: dict[str, Any], stream: Any, found: list[dict[str, Any]]) -> None:
        self.path, self.identity, self._stream, self._found = path, identity, stream, found

    @classmethod
    def open(cls, out: Path, identity: dict[str, Any]) -> DriveLog:
        path = out.with_name(out.name + ".partial")
        out.parent.mkdir(parents=True, exist_ok=True)  # a bad --out fails now, not after the suite
        identity = json.loads(json.dumps(identity))  # as it reads back: tuples are lists
        lines = complete_lines(path)
        found: list[dict[str, Any]] = []
        if path.exists() and path.stat().st_size:
            try:
                header = json.loads(lines[0][1]) if lines else None
            except json.JSONDecodeError:
                header = None
            if not isinstance(header, dict) or set(header) != set(identity):
                raise ValueError(f"{path} is not an interrupted evaluation's drives; remove it, or give another --out")
            differing = [key for key in identity if header[key] != identity[key]]
            if differing:
                raise ValueError(f"{path} holds drives of another evaluation ({', '.join(differing)} "
                                 "differ); remove it to start over, or give another --out")
            for number, line in lines[1:]:
                try:
                    found.append(json.loads(line))
                except json.JSONDecodeError as error:
                    raise ValueError(f"{path} line {number} is unreadable ({error}); remove the line, or the file "
                                     "to start over") from None
        cut_torn_line(path)  # only now: the file is known to be this evaluation's
        stream = open(path, "a" if lines else "w", encoding="utf-8")
        if not lines:
            append_json(stream, identity)
        return cls(path, identity, stream, found)

    def driven(self, routes: list[int], repetitions: int) -> list[RouteRecord]:
        """The logged drives among ``routes`` × ``repetitions``."""
        from common.sim.metrics import record_from_dict

        wanted = {(index, repetition) for index in routes for repetition in range(repetitions)}
        records = {(r.route_index, r.repetition): r for r in map(record_from_dict, self._found)}
        return [record for run, record in records.items() if run in wanted]

    def add(self, record: RouteRecord) -> None:
        from common.sim.metrics import record_to_dict

        append_json(self._stream, record_to_dict(record, flat=False))

    def close(self) -> None:
        self._stream.close()


def _write(args: argparse.Namespace, identity: dict[str, Any], who: str, summary: dict[str, float],
           records: list[RouteRecord], seconds: float, resumed: int) -> None:
    from common.atomic_file import write_atomically
    from common.sim.metrics import record_to_dict

    table_keys = {c.key for c in PAPER_COLUMNS} | {f"{c.key}/std" for c in PAPER_COLUMNS} | {
        "routes", "km_driven", "repetitions"}
    report = {
        "suite": args.suite,
        "policy": args.policy,
        "policy_sha256": identity["policy_sha256"],
        "commit": identity["commit"],
        "world": identity["world"],
        "repetitions": args.repetitions,
        "driver": who,
        "env": identity["env"],
        "seed": args.seed,
        "summary": {key: value for key, value in summary.items() if key in table_keys},
        "failures": {
            "ended_by": {k.removeprefix("ended/"): int(v) for k, v in summary.items() if k.startswith("ended/")},
            "infractions": {k.removeprefix("infractions/"): int(v) for k, v in summary.items()
                            if k.startswith("infractions/")},
        },
        "wall_seconds": seconds,
        "drives_resumed": resumed,
        "routes": [record_to_dict(record, flat=False) for record in records],
    }
    text = (json.dumps(report, indent=1) + "\n").encode()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_atomically(args.out, lambda stream: stream.write(text))  # an interrupted run keeps the old file


if __name__ == "__main__":
    sys.exit(main())
