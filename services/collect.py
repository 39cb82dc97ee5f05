"""planrl collect: drive an expert (a checkpoint or the scripted driver) and record a driving data set.

    planrl collect --policy models/planrl-compact.pt --suite leaderboard_training --out data/lb_train
    planrl collect --policy scripted --town Town01.xodr --episodes 20 --out data/t01 --envs 2

A route suite (--suite) drives each route once, in evaluation mode (leaderboard rules, the suite's
traffic); a town (--town) drives --episodes random routes in training mode, episode k seeded --seed + k
and cut at --steps steps. Each route or episode becomes one HDF5 file in --out (common/data/episode_file.py
lists the fields), and --out/index.json lists them with their route records; common.data.DrivingDataset
reads them back for training.

The BEV recorded is the policy's own: a checkpoint's, the one it was trained on (the shipped compact
model: 96 px); the scripted expert's is the paper's 192 px unless --preset names another (compact: 96 px,
the same 38.4 m field). Each file's attributes say which (``preset``, ``bev``).

Faults: a route that fails (an exception, or its process dying) is retried once, then recorded as failed.
Running the same command again resumes: finished routes are skipped, failed ones tried again.

Several machines: split the routes with --routes and merge the indexes, e.g. for 50 routes
    machine A: planrl collect ... --routes 0-24 --out data/lb/a
    machine B: planrl collect ... --routes 25-49 --out data/lb/b
    then, with both folders in one place: planrl collect --merge data/lb/a data/lb/b --out data/lb
(a zenoh work queue over the run's actors is not worth it for a fixed list of independent routes).
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from common.data.index import (
    INDEX_NAME,
    CollectionError,
    merge_indexes,
    new_index,
    read_index,
    settings_differences,
    write_index,
)
from services.drivers import DriverError, add_driver_options, carla_dir, driver_env, parse_routes, read_checkpoint


class InputError(Exception):
    """Bad input: printed as one line, exit status 2."""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="planrl collect", description=__doc__.split("\n\n")[0],
                                     epilog="\n\n".join(__doc__.split("\n\n")[1:]),
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", help='"scripted", or a checkpoint file (.pt) of planrl train / learner')
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--suite", help="route suite: every route once, evaluation mode (e.g. leaderboard_training)")
    where.add_argument("--town", help="town: random routes in training mode (a shipped name, a .xodr/.net.xml path, "
                                      "or a map of the CARLA folder, e.g. Town01.xodr)")
    parser.add_argument("--episodes", type=int, default=10, help="--town: episodes to drive (default %(default)s)")
    parser.add_argument("--steps", type=int, help="most steps per episode (default 1000 with --town, none with --suite)")
    parser.add_argument("--routes", help='subset of routes or episodes, e.g. "0-9" or "0-4,10,20-" (default all)')
    parser.add_argument("--envs", type=int, default=1, help="env processes driving in parallel (default %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="--town: episode k is seeded SEED + k (default %(default)s)")
    parser.add_argument("--preset", help="whose BEV to record (common/presets.py: paper 192 px, compact 96 px); "
                                         "default: the checkpoint's, paper for scripted")
    add_driver_options(parser, old_mode_alias=True)
    parser.add_argument("--carla-dir", type=Path, help="CARLA maps and routes (default $PLANRL_CARLA_DIR, else "
                                                       "../shared/carla beside the checkout)")
    parser.add_argument("--out", type=Path, help="collection folder (created; an existing one is resumed)")
    parser.add_argument("--merge", nargs="+", type=Path, metavar="FOLDER",
                        help="instead of collecting: join these collections' indexes into --out")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def resolve_town(town: str, carla: Path) -> str:
    from common.sim.sumo.towns import TOWNS

    if town in TOWNS:
        return town
    for candidate in (Path(town), carla / "maps" / "xodr" / town, carla / "maps" / "xodr" / f"{town}.xodr"):
        if candidate.is_file() and (candidate.suffix == ".xodr" or candidate.name.endswith(".net.xml")):
            return str(candidate.resolve())
    raise InputError(f"unknown town {town!r}: use one of {', '.join(TOWNS)}, a .xodr/.net.xml file, or a map "
                     f"in {carla / 'maps' / 'xodr'}")


def read_policy(spec: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """(settings naming the policy, env settings its run was trained with) for --policy."""
    if spec == "scripted":
        return {"policy": "scripted", "policy_sha256": ""}, {}
    try:
        checkpoint = read_checkpoint(spec)
    except DriverError as error:
        raise InputError(f"--policy: {error}") from None
    digest = hashlib.sha256(checkpoint.data).hexdigest()
    return ({"policy": str(checkpoint.path.resolve()), "policy_sha256": digest, "policy_run_config": checkpoint.run},
            checkpoint.env)


def choose_bev(preset: str | None, policy_settings: dict[str, Any], env: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """(preset name, the whole BevConfig as a dict) of the recording; sets ``env["bev"]`` for scripted."""
    from common.config import ConfigError, from_dict, to_dict
    from common.env_id import DEFAULT_ENV_ID
    from common.presets import get_preset
    from common.sim.bev import BevConfig

    scripted = policy_settings["policy"] == "scripted"
    name = preset or ("paper" if scripted else str(policy_settings["policy_run_config"].get("preset", "")))
    try:
        chosen = get_preset(name) if preset or scripted else None
        own = from_dict(BevConfig, env.get("bev", {}))
    except ConfigError as error:
        raise InputError(f"--preset: {error}" if preset else f"--policy: its BEV settings: {error}") from None
    if scripted:
        env.pop("bev", None)
        env.update(chosen.env_settings(DEFAULT_ENV_ID))
        return name, to_dict(chosen.bev)
    if chosen is not None and chosen.bev != own:
        raise InputError(f"--preset {name} draws a {chosen.bev.size_px} px BEV, but {policy_settings['policy']} was "
                         f"trained on {own.size_px} px: leave --preset out to record its own")
    return name, to_dict(own)


def plan_jobs(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """(collection settings, job per entry name) from the command line; InputError on bad input."""
    if args.out is None:
        raise InputError("--out is needed: the folder to write the collection to")
    if not args.policy:
        raise InputError("--policy is needed: a checkpoint file or scripted")
    if not (args.suite or args.town):
        raise InputError("say where to drive: --suite NAME (every route once) or --town NAME (random routes)")
    if args.envs < 1 or args.episodes < 1 or (args.steps is not None and args.steps < 1):
        raise InputError("--envs, --episodes and --steps must be at least 1")
    carla = carla_dir(args.carla_dir)
    policy_settings, env = read_policy(args.policy)
    try:
        env.update(driver_env(args, None if policy_settings["policy"] == "scripted" else env, args.policy))
    except DriverError as error:
        raise InputError(str(error)) from None
    preset, bev = choose_bev(args.preset, policy_settings, env)
    steps = args.steps or (0 if args.suite else 1000)
    env["max_episode_steps"] = steps
    if args.suite:
        from common.sim.suites import load_suite

        try:
            suite = load_suite(args.suite, carla if carla.is_dir() else None)
        except (ValueError, OSError) as error:
            hint = "" if carla.is_dir() else f" (looked in {carla}: pass --carla-dir or set PLANRL_CARLA_DIR)"
            raise InputError(f"--suite: {error}{hint}") from None
        env.update(mode="eval", suite=args.suite, carla_dir=str(carla) if carla.is_dir() else "")
        count, name, town = len(suite.entries), "route_{:04d}", ""
    else:
        town = resolve_town(args.town, carla)
        env.update(mode="train", towns=[town])
        count, name = args.episodes, "episode_{:04d}"
    settings = {
        **policy_settings, "sample": bool(args.sample), "action_mode": env["action_mode"], "suite": args.suite or "",
        "town": args.town or "", "episodes": count, "steps": steps, "seed": args.seed, "routes": args.routes or "all",
        "env": {key: value for key, value in env.items() if key != "carla_dir"},
    }
    attributes = {"policy": policy_settings["policy"], "policy_run_config": policy_settings.get("policy_run_config"),
                  "suite": args.suite or "", "planrl_version": _version(), "sampled": bool(args.sample),
                  "preset": preset, "bev": bev}
    jobs = {}
    try:
        selected = parse_routes(args.routes, count)
    except ValueError as error:
        raise InputError(str(error)) from None
    for key in selected:
        seed = args.seed + key
        jobs[name.format(key)] = {
            "key": key, "env": env, "policy": args.policy, "sample": bool(args.sample), "seed": seed,
            "reset_options": {"route_index": key} if args.suite else None,
            "path": str(args.out / f"{name.format(key)}.h5"), "attributes": {**attributes, "index": key},
        }
    print(f"recording a {bev['size_px']} px BEV at {bev['pixels_per_metre']:g} px/m"
          f"{f' (preset {preset})' if preset else ''}", file=sys.stderr)
    return settings, jobs


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("planrl")
    except PackageNotFoundError:
        return "unknown"


def prepare_out(out: Path | None, settings: dict[str, Any]) -> dict[str, Any]:
    """The index to continue: the one in ``out`` when it was collected the same way, else a new one."""
    if out is None:
        raise InputError("--out is needed: the folder to write the collection to")
    if out.exists() and not out.is_dir():
        raise InputError(f"--out: {out} is a file, not a folder")
    if out.is_dir() and (out / INDEX_NAME).is_file():
        try:
            index = read_index(out)
        except CollectionError as error:
            raise InputError(f"--out: {error}") from None
        differences = settings_differences(index["settings"], settings)
        if differences:
            raise InputError(f"--out: {out} holds a collection made with other settings ({'; '.join(differences)}); "
                             f"use another folder")
        index["settings"] = settings
        for stale in out.glob(".*.tmp"):  # files a killed run was writing
            stale.unlink(missing_ok=True)
        return index
    if out.is_dir() and any(out.iterdir()):
        raise InputError(f"--out: {out} is not empty and holds no {INDEX_NAME}; use an empty or new folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise InputError(f"--out: cannot create {out}: {error}") from None
    return new_index(settings)


_worker_envs: dict[str, Any] = {}
_worker_experts: dict[tuple, Any] = {}


def collect_one(job: dict[str, Any]) -> dict[str, Any]:
    """Worker side: drive one route or episode into its file; returns its record (and file size)."""
    import json

    import torch

    from common.data.recorder import PolicyExpert, ScriptedExpert, record_episode
    from common.sim.env import PlanRLEnv

    torch.set_num_threads(1)
    env_key = json.dumps(job["env"], sort_keys=True)
    if env_key not in _worker_envs:
        for old in _worker_envs.values():
            old.close()
        _worker_envs.clear()
        _worker_experts.clear()
        _worker_envs[env_key] = PlanRLEnv(**job["env"])
    env = _worker_envs[env_key]
    expert_key = (job["policy"], job["sample"])
    if expert_key not in _worker_experts:
        if job["policy"] == "scripted":
            _worker_experts[expert_key] = ScriptedExpert(env)
        else:
            from common.ppo.checkpoint import load_policy

            policy = load_policy(job["policy"], env.observation_space, env.action_space)
            _worker_experts[expert_key] = PolicyExpert(policy, job["sample"])
    path = Path(job["path"])
    try:
        record = record_episode(env, _worker_experts[expert_key], path, job["seed"], job["attributes"],
                                job["reset_options"])
    except BaseException:
        env.close()  # the simulation may be half-dead: the next job builds a fresh one
        _worker_envs.clear()
        _worker_experts.clear()
        raise
    return {"record": record, "bytes": path.stat().st_size}


def collect(settings: dict[str, Any], jobs: dict[str, dict[str, Any]], out: Path, index: dict[str, Any],
            workers: int, progress: bool = True) -> int:
    from tqdm import tqdm

    from common.data.jobs import Outcome, ignore_interrupts, run_jobs

    def finished(name: str) -> bool:
        entry = index["entries"].get(name, {})
        return entry.get("status") == "done" and (out / entry["file"]).is_file()

    todo = {name: job for name, job in jobs.items() if not finished(name)}
    skipped = len(jobs) - len(todo)
    if skipped:
        print(f"resuming {out}: {skipped} of {len(jobs)} already done", file=sys.stderr)
    write_index(out, index)
    totals = {"steps": 0, "bytes": 0}
    failed: list[str] = []
    started = time.perf_counter()
    bar = tqdm(total=len(todo), unit="route" if settings["suite"] else "episode", disable=not progress,
               dynamic_ncols=True)

    def report(outcome: Outcome) -> None:
        job = jobs[outcome.key]
        entry = {"key": job["key"], "file": Path(job["path"]).name, "attempts": outcome.attempts,
                 "errors": list(outcome.errors)}
        if outcome.ok:
            record = outcome.result["record"]
            entry.update(status="done", steps=record["steps"], bytes=outcome.result["bytes"], record=record)
            totals["steps"] += record["steps"]
            totals["bytes"] += outcome.result["bytes"]
        else:
            entry.update(status="failed", error=outcome.errors[-1])
            failed.append(f"{outcome.key}: {outcome.errors[-1]}")
        index["entries"][outcome.key] = entry
        write_index(out, index)
        bar.update(1)
        bar.set_postfix(steps=totals["steps"], steps_s=f"{totals['steps'] / (time.perf_counter() - started):.1f}",
                        failed=len(failed))

    try:
        with bar:
            run_jobs(todo, collect_one, workers, report, initializer=ignore_interrupts)
    except KeyboardInterrupt:
        for stale in out.glob(".*.tmp"):  # what the stopped workers were writing
            stale.unlink(missing_ok=True)
        print(f"\ninterrupted; {out / INDEX_NAME} lists what is done: run the same command again to resume",
              file=sys.stderr)
        return 130
    seconds = time.perf_counter() - started
    print(f"wrote {len(todo) - len(failed)} files to {out}: {totals['steps']} steps, "
          f"{totals['bytes'] / 1e6:.1f} MB, {seconds:.0f} s ({totals['steps'] / max(seconds, 1e-9):.1f} steps/s)")
    if failed:
        print(f"{len(failed)} failed after a retry (listed in the index; run again to retry):\n  "
              + "\n  ".join(failed), file=sys.stderr)
        return 1
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.merge:
            if args.out is None:
                raise InputError("--merge needs --out: the folder to write the joined index to")
            try:
                merged = merge_indexes(args.out, list(args.merge))
            except CollectionError as error:
                raise InputError(f"--merge: {error}") from None
            print(f"wrote {args.out / INDEX_NAME}: {len(merged['entries'])} finished files from {len(args.merge)} "
                  f"collections")
            return 0
        settings, jobs = plan_jobs(args)
        index = prepare_out(args.out, settings)
    except InputError as error:
        print(f"planrl collect: {error}", file=sys.stderr)
        return 2
    return collect(settings, jobs, args.out, index, args.envs, progress=not args.no_progress)


if __name__ == "__main__":
    sys.exit(main())
