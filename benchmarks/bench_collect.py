"""planrl collect's speed and size: steps/s with 1 and 2 env processes, and MB per 1000 recorded steps.

    python benchmarks/bench_collect.py --town grid_small --episodes 4 --steps 500 --envs 1 2

Runs the real command (scripted expert, or --policy CHECKPOINT) into a temporary folder once per --envs
value; steps/s is wall-clock from the first worker's start to the last file, so short runs include the
workers' start-up (a second or two each). On a shared 2-core machine a second process cannot help much.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from common.data import read_index
from services.collect import main as collect


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--policy", default="scripted")
    parser.add_argument("--town", default="grid_small")
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()
    for envs in args.envs:
        with tempfile.TemporaryDirectory() as folder:
            out = Path(folder) / "out"
            started = time.perf_counter()
            status = collect(["--policy", args.policy, "--town", args.town, "--episodes", str(args.episodes),
                              "--steps", str(args.steps), "--envs", str(envs), "--out", str(out), "--no-progress"])
            seconds = time.perf_counter() - started
            entries = [e for e in read_index(out)["entries"].values() if e["status"] == "done"]
            steps = sum(e["steps"] for e in entries)
            size = sum(e["bytes"] for e in entries) / 1e6
            print(f"--envs {envs}: {steps} steps in {seconds:.1f} s = {steps / seconds:.1f} steps/s, "
                  f"{size / steps * 1000:.2f} MB per 1000 steps (exit {status})")


if __name__ == "__main__":
    main()
