"""``planrl export``: a trained policy as one small file to share, evaluate, render or distil.

    planrl export runs/up/evaluation/best.pt models/planrl-compact.pt --note "best of 300k steps"

Keeps the weights, the policy and run settings (so ``planrl evaluate`` and ``planrl render`` rebuild the
env it was trained in) and the step count; drops what only resuming training needs (optimizer, RNG
states), about two thirds of a compact checkpoint.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="planrl export", description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoint", type=Path, help="a training checkpoint (checkpoint_*.pt or an evaluator's best.pt)")
    parser.add_argument("out", type=Path, help="the file to write")
    parser.add_argument("--note", default="", help="a line kept in the file, e.g. where it came from and how it scored")
    args = parser.parse_args(argv)
    from services.drivers import DriverError, read_checkpoint

    try:
        checkpoint = read_checkpoint(args.checkpoint)  # the same checks and messages as evaluate's
        from common.ppo.checkpoint import export_policy

        written = export_policy(checkpoint.data, args.out, args.note, origin=str(args.checkpoint))
    except (DriverError, ValueError, OSError) as error:
        print(f"planrl export: {error}", file=sys.stderr)
        return 2
    print(f"wrote {written} ({written.stat().st_size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
