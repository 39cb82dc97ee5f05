"""The paper's ablation at equal budget: Ours (plan + KF), Ours w/o KF, and Roach-style direct control.

    python -m benchmarks.ablation --steps 300000 --seeds 0
    python -m benchmarks.ablation --steps 300000 --seeds 0 1 2 --out docs/results/ablation --runs runs/ablation
    python -m benchmarks.ablation --steps 300000 --seeds 0 --suite procedural_eval --routes 0-3 --eval-envs 2

Each variant × seed is one ``planrl train --local`` run in ``<runs>/<variant>_s<seed>``, all with the
same preset, budget and ``--set`` overrides; only the env's action settings differ. Checkpoints are kept
every ``--eval-every`` env steps (rounded to whole updates) and each is scored by ``planrl evaluate`` on
``--suite``; the scores are cached beside the run. Rerunning the same command resumes: finished runs
are skipped, unfinished ones continue from their newest checkpoint, scored checkpoints are not scored
again. Writes ``ablation.json``, ``ablation.md`` (the paper's Table I columns, mean ± std over seeds)
and PNG curves to ``--out``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
import shlex
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from benchmarks import ablation_report
from common.presets import PRESETS

VARIANTS: dict[str, tuple[str, ...]] = {
    "plan": ("action_mode=plan", "feasibility_check=true"),
    "plan_no_kf": ("action_mode=plan", "feasibility_check=false"),
    "control": ("action_mode=control",),
}
"""Built-in variants: env settings (``--set env.KEY=VALUE``) of each training run."""
TOWN_ENV_ID = "PlanRL/Town-v0"
SESSIONS_NAME = "ablation_sessions.json"
SAVE_EVERY_UPDATES = 10
"""Most updates between saved checkpoints (compact: about 20k env steps, a few minutes on 2 cores)."""
_NAME = re.compile(r"^[A-Za-z0-9_-]+$")


class AblationError(ValueError):
    """Bad input; the message says what to change."""


@dataclasses.dataclass(frozen=True)
class Run:
    variant: str
    seed: int
    directory: Path
    command: list[str]


def _custom_variant(text: str) -> tuple[str, tuple[str, ...]]:
    name, colon, settings = text.partition(":")
    pairs = tuple(part.strip() for part in settings.split(",") if part.strip())
    if not colon or not _NAME.match(name) or not all("=" in pair for pair in pairs):
        raise AblationError(f"--variant takes NAME:KEY=VALUE[,KEY=VALUE...], e.g. wide:arena_half_width=2.0; got {text!r}")
    return name, pairs


def choose_variants(names: Sequence[str] | None, custom: Sequence[str]) -> dict[str, tuple[str, ...]]:
    """The built-ins named by --variants (all when neither option is given) and the --variant ones."""
    chosen: dict[str, tuple[str, ...]] = {}
    for name in names if names is not None else ([] if custom else list(VARIANTS)):
        if name not in VARIANTS:
            raise AblationError(f"unknown variant {name!r}; built-in: {', '.join(VARIANTS)} (or define one with --variant)")
        chosen[name] = VARIANTS[name]
    for text in custom:
        name, settings = _custom_variant(text)
        if name in chosen:
            raise AblationError(f"variant {name!r} is given twice")
        chosen[name] = settings
    return chosen


def cadence(args: argparse.Namespace) -> tuple[str, int, int, int, int]:
    """(preset, env steps per update, updates between scored checkpoints, updates between saved ones,
    checkpoints to keep), from the same configuration ``planrl train`` builds, so the cadence lands on
    the updates it really runs."""
    from common.config import ConfigError
    from common.ppo.update import resolve_device
    from common.presets import default_preset
    from services.train import build_config

    preset = args.preset
    if preset == "auto":
        preset = default_preset(resolve_device("auto").type == "cuda")
    overrides = list(args.set) + ([f"num_envs={args.num_envs}"] if args.num_envs else [])
    try:
        config = build_config(preset, None, overrides, None)
    except ConfigError as error:
        raise AblationError(f"--set: {error}") from None
    per_update = config.segment_length * config.num_envs
    every = max(1, round(args.eval_every / per_update))
    # Saved more often than scored, so that a run killed outright loses little; scored ones are multiples.
    save_every = min(every, SAVE_EVERY_UPDATES)
    every = max(1, round(every / save_every)) * save_every
    updates = math.ceil(args.steps / per_update)
    # Every checkpoint stays; the margin covers the extra ones a Ctrl-C writes.
    return preset, per_update, every, save_every, math.ceil(updates / save_every) + 20


def plan_runs(args: argparse.Namespace, variants: dict[str, tuple[str, ...]], preset: str, save_every: int,
              keep: int) -> list[Run]:
    runs = []
    for variant, settings in variants.items():
        for seed in args.seeds:
            directory = args.runs / f"{variant}_s{seed}"
            command = [sys.executable, "-m", "services.cli", "train", "--local", "--run-dir", str(directory),
                       "--steps", str(args.steps), "--seed", str(seed), "--preset", preset]
            command += ["--env-id", args.env_id] if args.env_id else []
            command += ["--num-envs", str(args.num_envs)] if args.num_envs else []
            command += [] if sys.stderr.isatty() else ["--no-progress"]
            for override in (f"checkpoint_every={save_every}", f"keep_checkpoints={keep}", *args.set,
                             *(f"env.{setting}" for setting in settings)):
                command += ["--set", override]
            runs.append(Run(variant, seed, directory, command))
    return runs


def checkpoint_steps(path: Path) -> tuple[int, int]:
    """(update, env steps) a checkpoint was written at."""
    import torch

    learner = torch.load(path, map_location="cpu", weights_only=True)["learner"]
    return int(learner["update_count"]), int(learner["env_steps"])


def trained_steps(directory: Path) -> int:
    from common.ppo.checkpoint import latest_checkpoint

    newest = latest_checkpoint(directory / "checkpoints")
    return checkpoint_steps(newest)[1] if newest is not None else 0


def git_state() -> dict[str, Any]:
    def git(*arguments: str) -> str:
        try:
            done = subprocess.run(["git", *arguments], capture_output=True, text=True, timeout=30)
        except OSError:
            return ""
        return done.stdout.strip() if done.returncode == 0 else ""

    return {"commit": git("rev-parse", "HEAD") or "unknown", "dirty": bool(git("status", "--porcelain"))}


def _record_session(run: Run, git: dict[str, Any]) -> None:
    path = run.directory / SESSIONS_NAME
    sessions = json.loads(path.read_text()) if path.exists() else []
    sessions.append({**git, "command": shlex.join(run.command), "from_steps": trained_steps(run.directory),
                     "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
    run.directory.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(sessions, indent=1) + "\n")


def _run_training(command: list[str]) -> int:
    """Run ``planrl train`` to its end; a SIGTERM to the ablation reaches it as Ctrl-C, so it saves first."""
    process = subprocess.Popen(command)
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: process.send_signal(signal.SIGINT))
    try:
        return process.wait()
    finally:
        signal.signal(signal.SIGTERM, previous)


def train_runs(runs: list[Run], steps: int, git: dict[str, Any]) -> list[str]:
    """Train every unfinished run; returns the failures. Ctrl-C stops the ablation (the run saves first)."""
    failures = []
    for run in runs:
        done = trained_steps(run.directory)
        if done >= steps:
            print(f"[{run.variant} s{run.seed}] finished ({done} env steps), skipped", file=sys.stderr)
            continue
        print(f"[{run.variant} s{run.seed}] training {done} -> {steps} env steps: {shlex.join(run.command)}",
              file=sys.stderr, flush=True)
        _record_session(run, git)
        status = _run_training(run.command)
        if status == 130:
            raise KeyboardInterrupt
        if status != 0:
            failures.append(f"{run.variant} s{run.seed}: planrl train exited {status}")
    return failures


def evaluation_tag(suite: str, routes: str | None) -> str:
    tag = Path(suite).stem + (f"_routes{routes}" if routes else "")
    return re.sub(r"[^A-Za-z0-9_.-]", "-", tag)


def evaluate_run(run: Run, args: argparse.Namespace, every: int) -> tuple[list[dict[str, Any]], list[str]]:
    """Score the run's cadence checkpoints and its newest one with ``planrl evaluate``, cached per file."""
    from common.ppo.checkpoint import list_checkpoints

    checkpoints = list_checkpoints(run.directory / "checkpoints")
    folder = run.directory / "evaluation" / evaluation_tag(args.suite, args.routes)
    scores, failures = [], []
    for path in checkpoints:
        update, steps = checkpoint_steps(path)
        if update % every and path != checkpoints[-1]:
            continue  # written by a Ctrl-C between cadence points
        score: dict[str, Any] = {"checkpoint": path.name, "update": update, "env_steps": steps}
        # The mode of the policy's distributions is what "best" is judged by; sampled actions are how it
        # drove while it trained, and early on the two can differ completely.
        for prefix, sample in (("", False), *((("sampled_", True),) if args.sampled else ())):
            out = folder / f"{path.stem}{'_sampled' if sample else ''}.json"
            command = [sys.executable, "-m", "services.cli", "evaluate", "--policy", str(path), "--suite",
                       args.suite, "--envs", str(args.eval_envs), "--out", str(out), "--no-progress"]
            command += ["--routes", args.routes] if args.routes else []
            command += ["--sample"] if sample else []
            if not out.exists():
                print(f"[{run.variant} s{run.seed}] scoring {path.name} ({steps} env steps"
                      f"{', sampled actions' if sample else ''})", file=sys.stderr, flush=True)
                status = subprocess.run(command, stdout=subprocess.DEVNULL).returncode
                if status == 130:
                    raise KeyboardInterrupt
                if status != 0 or not out.exists():
                    failures.append(f"{run.variant} s{run.seed} {path.name}: planrl evaluate exited {status}")
                    continue
            summary = json.loads(out.read_text())["summary"]
            score.update({f"{prefix}results": str(out), f"{prefix}command": shlex.join(command),
                          **{f"{prefix}{key}": value for key, value in summary.items()}})
        if "results" in score:
            scores.append(score)
    return scores, failures


def evaluation_unavailable(args: argparse.Namespace) -> str | None:
    """Why checkpoints cannot be scored here, or None."""
    from services.cli import COMMANDS

    if args.no_eval:
        return "--no-eval"
    if args.env_id and args.env_id != TOWN_ENV_ID:
        return f"planrl evaluate scores {TOWN_ENV_ID} route suites, these runs train on {args.env_id}"
    if "evaluate" not in COMMANDS:  # the command the subprocesses run, whatever else is importable
        return "this checkout has no planrl evaluate command"
    return None


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.ablation", description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=300_000, help="env-step budget of every run (default 300000)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="training seeds (default 0)")
    parser.add_argument("--variants", nargs="+", help=f"built-in variants to run (default all: {', '.join(VARIANTS)})")
    parser.add_argument("--variant", action="append", default=[], metavar="NAME:KEY=VALUE,...",
                        help="an extra variant given by its env settings, e.g. rule:action_mode=plan,rule_brake=true")
    parser.add_argument("--out", type=Path, default=Path("docs/results/ablation"), help="where the table, JSON and PNGs go")
    parser.add_argument("--runs", type=Path, default=Path("runs/ablation"), help="where the training runs go")
    parser.add_argument("--preset", default="auto", choices=("auto", *PRESETS),
                        help="preset of every run; auto: paper on a GPU, compact otherwise (resolved once here)")
    parser.add_argument("--num-envs", type=int, help="env processes per run (planrl train's default otherwise)")
    parser.add_argument("--env-id", help=f"env of the runs (default {TOWN_ENV_ID}); others cannot be scored")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a planrl train setting for every run, e.g. ppo.epochs=10")
    parser.add_argument("--eval-every", type=int, default=25_000, help="env steps between scored checkpoints (default 25000)")
    parser.add_argument("--suite", default="procedural_eval", help="route suite to score on (default procedural_eval)")
    parser.add_argument("--routes", help="route indices of the suite, e.g. 0,3 or 0-4 (default all)")
    parser.add_argument("--eval-envs", type=int, default=1, help="env processes of each planrl evaluate (default 1)")
    parser.add_argument("--sampled", action="store_true",
                        help="also score every checkpoint by sampled actions (planrl evaluate --sample); twice the time")
    parser.add_argument("--no-eval", action="store_true", help="train and write the training curves only")
    parser.add_argument("--dry-run", action="store_true", help="print the training commands and stop")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = _parser().parse_args(argv)
    try:
        for name, value, least in (("--steps", args.steps, 1), ("--eval-every", args.eval_every, 1),
                                   ("--eval-envs", args.eval_envs, 1), ("--num-envs", args.num_envs or 1, 1)):
            if value < least:
                raise AblationError(f"{name} must be at least {least}, got {value}")
        if len(set(args.seeds)) != len(args.seeds):
            raise AblationError(f"--seeds repeats a seed: {args.seeds}")
        variants = choose_variants(args.variants, args.variant)
        preset, per_update, every, save_every, keep = cadence(args)
    except AblationError as error:
        print(f"ablation: {error}", file=sys.stderr)
        return 2
    runs = plan_runs(args, variants, preset, save_every, keep)
    if args.dry_run:
        print("\n".join(shlex.join(run.command) for run in runs))
        return 0
    git = git_state()
    try:
        failures = train_runs(runs, args.steps, git)
        skipped = evaluation_unavailable(args)
        evaluations: dict[tuple[str, int], list[dict[str, Any]]] = {}
        if skipped:
            print(f"ablation: checkpoints not scored: {skipped}", file=sys.stderr)
        else:
            for run in runs:
                evaluations[run.variant, run.seed], failed = evaluate_run(run, args, every)
                failures += failed
    except KeyboardInterrupt:
        print("\nablation: interrupted; rerun the same command to continue", file=sys.stderr)
        return 130
    setup = {
        "command": shlex.join([sys.executable, "-m", "benchmarks.ablation", *argv]), "git": git,
        "steps": args.steps, "seeds": args.seeds, "preset": preset, "env_id": args.env_id or TOWN_ENV_ID,
        "overrides": args.set, "variants": {name: list(settings) for name, settings in variants.items()},
        "env_steps_per_update": per_update, "checkpoint_every_updates": save_every, "scored_every_updates": every,
        "evaluation": None if skipped else {"suite": args.suite, "routes": args.routes, "envs": args.eval_envs,
                                            "sampled": args.sampled},
        "evaluation_skipped": skipped, "failures": failures,
    }
    written = ablation_report.write(args.out, setup, [
        {"variant": run.variant, "seed": run.seed, "directory": run.directory, "steps": trained_steps(run.directory),
         "training_commands": _sessions(run), "evaluations": evaluations.get((run.variant, run.seed), [])}
        for run in runs])
    print(f"wrote {', '.join(str(path) for path in written)}", file=sys.stderr)
    for failure in failures:
        print(f"ablation: {failure}", file=sys.stderr)
    return 1 if failures else 0


def _sessions(run: Run) -> list[dict[str, Any]]:
    path = run.directory / SESSIONS_NAME
    return json.loads(path.read_text()) if path.exists() else []


if __name__ == "__main__":
    sys.exit(main())
