"""Per-ego env steps/s with K egos sharing a town, resets included: ``bench_env.py --egos`` runs this.

Every row runs in a process of its own (libsumo: one simulation per process), started as
``python benchmarks/ego_rates.py ...`` and driven over its stdin/stdout one JSON line at a time; rows take
turns of about ``--chunk`` ego steps, never at once, so a busy neighbour slows them alike. Random actions
(a seeded action space), so episodes are short, as in early training: every reset is timed. Rows:

- ``a town per ego``: PlanRLEnv, one ego, SUMO restarted on every reset (the actor's env before shared
  towns); with ``--baseline-tree DIR`` this row runs from another checkout instead (e.g. ``git archive
  main | tar -x -C DIR``), so one run compares the old code with the new.

Every row is first stepped ``--warmup`` town steps untimed (the egos of a town start their first
episodes together; after about an episode's length they end and restart at random times, as in training).
- ``K egos, one town``: TownVectorEnv with K egos (re-placed alone; SUMO restarts after
  ``EnvConfig.episodes_per_town`` episodes).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

PHASES = ("world", "raster", "planner", "controller", "reward")


def build(args: argparse.Namespace):
    """The row's env (lazily imported: a baseline checkout may lack TownVectorEnv)."""
    from common.config import from_dict
    from common.presets import PRESETS
    from common.sim.env import EnvConfig, PlanRLEnv

    settings = {"towns": [args.town], "vehicles": [args.vehicles, args.vehicles + 1],
                "pedestrians": [args.pedestrians, args.pedestrians + 1],
                **PRESETS[args.preset].env_settings("PlanRL/Town-v0")}
    if args.episodes_per_town:
        settings["episodes_per_town"] = args.episodes_per_town
    config = from_dict(EnvConfig, settings)
    if args.egos == 0:
        return PlanRLEnv(config)
    from common.sim.multi_env import TownVectorEnv

    return TownVectorEnv(args.egos, config)


class Row:
    """One env stepped with random actions; counts ego steps, episodes, and time in resets."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.env = build(args)
        self.single = args.egos == 0
        self.egos = 1 if self.single else args.egos
        self.env.action_space.seed(args.seed)
        self.env.reset(seed=args.seed)
        self.seed = args.seed
        self.seconds = self.resets = 0.0
        self.ego_steps = self.episodes = 0
        self.before = self._phases()
        self.restarts_before = 0 if self.single else self.env.town_restarts
        self.timings_before = {} if self.single else dict(self.env.timings)

    def _phases(self) -> dict[str, float]:
        timings = [self.env.timings] if self.single else [ego.timings for ego in self.env.egos]
        return {phase: sum(t[phase] for t in timings) for phase in PHASES}

    def run(self, town_steps: int, timed: bool) -> None:
        started = time.perf_counter()
        for _ in range(town_steps):
            _, _, terminated, truncated, _ = self.env.step(self.env.action_space.sample())
            ended = np.asarray(terminated) | np.asarray(truncated)
            if self.single and ended:
                self.seed += 1
                reset_started = time.perf_counter()
                self.env.reset(seed=self.seed)
                self.resets += (time.perf_counter() - reset_started) if timed else 0.0
            if timed:
                self.episodes += int(np.sum(ended))
        if timed:
            self.seconds += time.perf_counter() - started
            self.ego_steps += town_steps * self.egos
        else:
            self.before = self._phases()
            if not self.single:
                self.restarts_before = self.env.town_restarts
                self.timings_before = dict(self.env.timings)

    def report(self) -> dict:
        spent = {phase: value - self.before[phase] for phase, value in self._phases().items()}
        if self.single:
            restarts, restart_s, replace_s = self.episodes, self.resets, 0.0
        else:
            restarts = self.env.town_restarts - self.restarts_before
            restart_s = self.env.timings["restart"] - self.timings_before["restart"]
            replace_s = self.env.timings["replace"] - self.timings_before["replace"]
        return {"ego_steps": self.ego_steps, "seconds": self.seconds, "episodes": self.episodes,
                "restarts": restarts, "restart_s": restart_s, "replace_s": replace_s, "phases": spent}


def serve(args: argparse.Namespace) -> None:
    """Child: build the row, answer "warm n" / "time n" (town steps) and "report" on stdout."""
    row = Row(args)
    print(json.dumps("ready"), flush=True)
    for line in sys.stdin:
        command, *values = json.loads(line)
        if command == "report":
            print(json.dumps(row.report()), flush=True)
            return
        row.run(int(values[0]), timed=command == "time")
        print(json.dumps("ok"), flush=True)


class Child:
    def __init__(self, label: str, egos: int, args: argparse.Namespace, tree: str | None = None) -> None:
        self.label, self.egos = label, max(egos, 1)
        env = dict(os.environ, PYTHONPATH=tree or os.environ.get("PYTHONPATH", ""))
        # Run by path, so ``common`` comes from PYTHONPATH (a baseline tree has no benchmarks/ego_rates.py).
        command = [sys.executable, os.path.abspath(__file__), "--egos", str(egos), "--preset", args.preset,
                   "--town", args.town, "--vehicles", str(args.vehicles), "--pedestrians", str(args.pedestrians),
                   "--seed", str(args.seed), "--episodes-per-town", str(args.episodes_per_town)]
        self.process = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)

    def ask(self, *message):
        self.process.stdin.write(json.dumps(message) + "\n")
        self.process.stdin.flush()
        return json.loads(self.process.stdout.readline())

    def wait_ready(self) -> None:
        answer = json.loads(self.process.stdout.readline())
        if answer != "ready":
            raise RuntimeError(f"{self.label}: {answer}")


def measure(args: argparse.Namespace) -> None:
    if args.baseline_tree:
        rows = [Child(f"a town per ego ({os.path.basename(args.baseline_tree.rstrip('/'))})", 0, args,
                      args.baseline_tree)]
    else:
        rows = [Child("a town per ego", 0, args)]
    rows += [Child(f"{k} egos, one town", k, args) for k in args.egos]
    for row in rows:
        row.wait_ready()
    for row in rows:  # the same town steps for all, so the egos' episodes have spread out in time
        row.ask("warm", args.warmup)
    for _ in range(0, args.steps, args.chunk):
        for row in rows:  # one at a time: the rows never compete for the cores
            row.ask("time", max(1, args.chunk // row.egos))
    baseline = None
    print(f"{args.preset} preset, {args.town}, {args.vehicles} vehicles, {args.pedestrians} pedestrians, "
          f"random actions, resets included")
    for row in rows:
        found = row.ask("report")
        rate = found["ego_steps"] / found["seconds"]
        baseline = baseline or rate
        per_step = {phase: 1e3 * value / found["ego_steps"] for phase, value in found["phases"].items()}
        print(f"{row.label:32s} {rate:6.0f} ego steps/s  x{rate / baseline:.2f}  | {found['episodes']:4d} episodes, "
              f"{found['restarts']:3d} SUMO starts ({100 * found['restart_s'] / found['seconds']:4.1f}% of time), "
              f"re-placing {100 * found['replace_s'] / found['seconds']:4.1f}%")
        print(f"{'':32s} per ego step [ms]: " + ", ".join(f"{phase} {value:.2f}" for phase, value in per_step.items()))
        row.process.wait(timeout=60)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--egos", type=int, nargs="*", default=[1, 4, 8, 16], help="K per row (0: PlanRLEnv)")
    parser.add_argument("--preset", default="compact")
    parser.add_argument("--town", default="grid_two_lane")
    parser.add_argument("--vehicles", type=int, default=80)
    parser.add_argument("--pedestrians", type=int, default=80)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes-per-town", type=int, default=0, help="0: EnvConfig's default")
    args = parser.parse_args()
    serve(argparse.Namespace(**{**vars(args), "egos": args.egos[0]}))


if __name__ == "__main__":
    main()
