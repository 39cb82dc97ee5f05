"""What ``planrl evaluate``, ``collect`` and ``render`` share: the driver options, reading a checkpoint as a
driver, finding CARLA data, choosing routes.

A checkpoint stores the run's settings beside the weights (``common.ppo.checkpoint.run_settings``); their
``env`` settings say how the policy's actions are executed (action mode, feasibility check, rule brake)
and what it sees (BEV, world), so they are carried over to the evaluation env. Settings that only choose the training task are not.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from common.env_id import DEFAULT_ENV_ID

CARLA_DIR_VARIABLE = "PLANRL_CARLA_DIR"
TRAINING_ONLY = ("mode", "towns", "vehicles", "pedestrians", "suite", "route_index", "carla_dir",
                 "max_episode_steps")
"""EnvConfig fields of a training run that an evaluation sets itself."""


ACTION_MODES = ("plan", "control")


class DriverError(ValueError):
    """A checkpoint or data folder the user named cannot be used; the message says why."""


def add_driver_options(parser: argparse.ArgumentParser, *, old_mode_alias: bool = False) -> None:
    """How the driver acts: --action-mode, --no-feasibility, --rule-brake, --sample (read by ``driver_env``).
    ``old_mode_alias``: also take the deprecated ``--mode`` of render and collect (elsewhere ``--mode`` is
    zenoh's)."""
    group = parser.add_argument_group("driver")
    group.add_argument("--action-mode", choices=ACTION_MODES,
                       help="plan (trajectory planner + PID; the scripted driver's default) or control (Roach's "
                            "direct control); a checkpoint drives in the mode it was trained in")
    if old_mode_alias:
        group.add_argument("--mode", choices=ACTION_MODES, dest="old_mode", help=argparse.SUPPRESS)
    group.add_argument("--no-feasibility", action="store_true", help="plan mode without the feasibility check")
    group.add_argument("--rule-brake", action="store_true", help="add the emergency-brake rule ('+ Rule')")
    group.add_argument("--sample", action="store_true",
                       help="a checkpoint acts by sampling its Beta distribution (seeded; as it trained) instead "
                            "of taking its mode")


def driver_env(args: argparse.Namespace, trained: Mapping[str, Any] | None, name: str = "the checkpoint") -> dict[str, Any]:
    """The env settings the driver options give (action mode, feasibility check, rule brake). ``trained``:
    the checkpoint's env settings, None for a scripted driver; a checkpoint keeps its action mode, and an
    --action-mode other than it is a DriverError."""
    mode = args.action_mode
    if getattr(args, "old_mode", None):
        print("--mode is deprecated here: use --action-mode", file=sys.stderr)
        mode = mode or args.old_mode
    settings: dict[str, Any] = {"feasibility_check": False} if args.no_feasibility else {}
    settings.update({"rule_brake": True} if args.rule_brake else {})
    if trained is None:
        return {**settings, "action_mode": mode or "plan"}
    saved = trained.get("action_mode", "plan")
    if mode and mode != saved:
        raise DriverError(f"{name} was trained in {saved} mode; --action-mode {mode} does not fit its actions")
    return {**settings, "action_mode": saved}


@dataclasses.dataclass(frozen=True)
class Checkpoint:
    path: Path
    data: bytes
    env_id: str
    env: dict[str, Any]
    """The run's env settings that matter for acting (TRAINING_ONLY left out); {} when it stored none."""
    run: dict[str, Any]
    """The whole run configuration the checkpoint stored; {} when it stored none."""


def read_checkpoint(path: str | Path) -> Checkpoint:
    """A checkpoint file's bytes and its run's env settings, or a DriverError saying what is wrong."""
    from common.ppo.checkpoint import observation_settings, read_payload, run_settings

    path = Path(path)
    if not path.is_file():
        raise DriverError(f"checkpoint {path} not found (give a checkpoint file or 'scripted')")
    try:
        data = path.read_bytes()
        _, payload = read_payload(data)
    except OSError as error:
        raise DriverError(f"cannot read checkpoint {path}: {error.strerror or error}") from None
    except ValueError as error:  # says why in its own words: torch's may advise unsafe loading
        raise DriverError(f"cannot read checkpoint {path}: {str(error).removeprefix('checkpoint bytes: ')}") from None
    if not isinstance(payload, dict) or "learner" not in payload or "policy_config" not in payload:
        raise DriverError(f"{path} is not a PlanRL checkpoint (no policy weights and settings in it)")
    extra = payload.get("extra") or {}
    run = run_settings(extra)
    env = {key: value for key, value in (run.get("env") or {}).items() if key not in TRAINING_ONLY}
    env.update(observation_settings(payload))  # the BEV its policy was trained on, as the checkpoint recorded it
    return Checkpoint(path, data, str(run.get("env_id", DEFAULT_ENV_ID)), env, run)


def load_checkpoint_policy(checkpoint: Checkpoint, observation_space: Any, action_space: Any) -> Any:
    """The checkpoint's policy for these spaces, or a DriverError (format, or spaces it was not trained on)."""
    from common.ppo.checkpoint import load_policy

    try:
        return load_policy(checkpoint.data, observation_space, action_space)
    except Exception as error:  # noqa: BLE001 - shape mismatches and bad configs all mean "not for this env"
        raise DriverError(f"cannot use checkpoint {checkpoint.path} here: {type(error).__name__}: "
                          f"{str(error).splitlines()[0] if str(error) else ''}") from None


def carla_dir(given: str | Path | None) -> Path:
    """--carla-dir, else $PLANRL_CARLA_DIR, else ../shared/carla beside the checkout (may not exist)."""
    if given:
        return Path(given)
    if os.environ.get(CARLA_DIR_VARIABLE):
        return Path(os.environ[CARLA_DIR_VARIABLE])
    return Path(__file__).resolve().parents[2] / "shared" / "carla"


def is_carla_suite(name: str) -> bool:
    return name.startswith(("nocrash_", "leaderboard_"))


def parse_routes(text: str | None, count: int) -> list[int]:
    """'0,3,7', '2-5' (inclusive) or '20-' (to the end) as sorted indices of ``count`` routes; all of them
    for None or ''; ValueError saying what is wrong otherwise."""
    if not text:
        return list(range(count))
    chosen: set[int] = set()
    for part in text.split(","):
        first, dash, last = part.strip().partition("-")
        if not first.isdigit() or (last and not last.isdigit()):
            raise ValueError(f"--routes takes indices like 0,3,7, 2-5 or 20-, got {text!r}")
        low = int(first)
        high = (int(last) if last else count - 1) if dash else low
        if high < low and last:
            raise ValueError(f"--routes: {part.strip()!r} runs backwards; write the lower index first, "
                             f"{high}-{low}")
        if not (low < count and high < count):
            raise ValueError(f"--routes: {part.strip()!r} is outside the routes 0-{count - 1}")
        chosen.update(range(low, high + 1))
    return sorted(chosen)
