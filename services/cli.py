"""The ``planrl`` command: one entry point, one sub-command per capability.

    planrl --help
    planrl <command> --help

Sub-commands are imported only when chosen, so ``planrl --help`` stays instant and a command never pays
for another's imports (torch, SUMO, zenoh). Each command module has ``main(argv) -> int``.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Sequence

# name -> (module with main(argv) -> int, one line of help)
COMMANDS: dict[str, tuple[str, str]] = {
    "evaluate": ("services.evaluate", "score a driver (checkpoint or scripted) on a route suite: the paper's table"),
    "render": ("services.render", "record an episode of the driving env to an MP4 or GIF"),
    "train": ("services.train", "train on this machine: env processes + PPO learner (--local)"),
    "up": ("services.up", "a whole run on this machine: router, learner, actors, evaluator over zenoh"),
    "learner": ("services.learner.main", "the PPO learner service (segments in, weights and checkpoints out)"),
    "actor": ("services.actor.main", "an actor service: env processes acting with the newest weights"),
    "evaluator": ("services.evaluator.main", "the evaluator service: scores checkpoints, answers queries"),
    "results": ("services.results", "print a run's evaluation results, asked over zenoh"),
    "router": ("services.router", "a zenoh router for runs across machines"),
    "export": ("services.export", "write a trained policy as a small file to share (no optimizer state)"),
    "collect": ("services.collect", "record a driving data set (HDF5) with a checkpoint or the scripted expert"),
    "serial": ("services.serial", "actor, learner and evaluator parts in one process, no zenoh (debugging)"),
}


def usage() -> str:
    width = max((len(name) for name in COMMANDS), default=0)
    lines = [
        "usage: planrl <command> [options]",
        "",
        "PlanRL trains reinforcement-learning driving experts that plan trajectories.",
        "",
        "commands:",
    ]
    lines += [f"  {name:<{width}}  {text}" for name, (_, text) in COMMANDS.items()]
    lines += ["", "Run 'planrl <command> --help' for a command's options."]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    name, rest = args[0], args[1:]
    if name not in COMMANDS:
        print(f"planrl: unknown command {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[name][0])
    return int(module.main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
