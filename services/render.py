"""planrl render: record one episode of the driving env as an MP4 or GIF (the paper's Fig. 3 view).

    planrl render --town grid_small --policy scripted --steps 300 --out episode.mp4
    planrl render --mode control --policy random --vehicles 40 --out random.gif
    planrl render --policy checkpoint --checkpoint runs/x/checkpoints/latest.pt --out expert.mp4

The picture shows the BEV in colour, the planned trajectory in green and a caption line per step.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

Policy = Callable[[dict[str, np.ndarray]], np.ndarray]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="planrl render", description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("episode.mp4"), help="output file, .mp4 or .gif")
    parser.add_argument("--town", default="grid_small", help="town name (common.sim.towns) or map path")
    parser.add_argument("--mode", choices=("plan", "control"), default="plan",
                        help="action mode: plan (trajectory planner + PID) or control (Roach's direct control)")
    parser.add_argument("--no-feasibility", action="store_true", help="plan mode without the feasibility check")
    parser.add_argument("--rule-brake", action="store_true", help="add the emergency-brake rule ('+ Rule')")
    parser.add_argument("--policy", choices=("scripted", "random", "checkpoint"), default="scripted",
                        help="who drives: the route-following script, uniform random actions, or a checkpoint")
    parser.add_argument("--checkpoint", type=Path, help="checkpoint file for --policy checkpoint")
    parser.add_argument("--steps", type=int, default=300, help="most steps to record (10 per second)")
    parser.add_argument("--vehicles", type=int, default=30, help="NPC vehicles")
    parser.add_argument("--pedestrians", type=int, default=30, help="pedestrians")
    parser.add_argument("--seed", type=int, default=0, help="episode seed")
    parser.add_argument("--scale", type=int, default=2, help="picture pixels per BEV pixel")
    return parser


def _checkpoint_policy(path: Path, env) -> Policy:
    """The checkpoint's policy, acting deterministically (the Beta mode) on one observation at a time."""
    from common.ppo.checkpoint import load_policy

    network = load_policy(path, env.observation_space, env.action_space)

    def act(observation: dict[str, np.ndarray]) -> np.ndarray:
        batch = {key: value[None] for key, value in observation.items()}
        return np.asarray(network.act(batch, deterministic=True).action, np.float32)[0]

    return act


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.out.suffix.lower() not in (".mp4", ".gif"):
        print(f"planrl render: --out must end in .mp4 or .gif, got {args.out}", file=sys.stderr)
        return 2
    if args.policy == "checkpoint" and args.checkpoint is None:
        print("planrl render: --policy checkpoint needs --checkpoint PATH", file=sys.stderr)
        return 2

    from common.sim.env import EnvConfig, PlanRLEnv
    from common.sim.render import VideoWriter
    from common.sim.scripted import ScriptedDriver

    config = EnvConfig(action_mode=args.mode, feasibility_check=not args.no_feasibility,
                       rule_brake=args.rule_brake, towns=(args.town,),
                       vehicles=(args.vehicles, args.vehicles + 1),
                       pedestrians=(args.pedestrians, args.pedestrians + 1))
    from common.sim.world import WorldError

    # A checkpoint's policy sees the BEV it was trained on (the compact preset's 96 px, say).
    settings = {}
    if args.policy == "checkpoint":
        from common.ppo.checkpoint import observation_settings

        try:
            settings = observation_settings(args.checkpoint)
        except (OSError, ValueError, RuntimeError) as error:
            print(f"planrl render: cannot read {args.checkpoint}: {error}", file=sys.stderr)
            return 2
    env = PlanRLEnv(config, render_mode="rgb_array", **settings)
    try:
        try:
            observation, _ = env.reset(seed=args.seed)
            env.action_space.seed(args.seed)
            if args.policy == "checkpoint":
                policy = _checkpoint_policy(args.checkpoint, env)
        except (WorldError, ValueError, OSError) as error:
            print(f"planrl render: {error}", file=sys.stderr)
            return 2
        if args.policy == "random":
            policy = lambda _: env.action_space.sample()  # noqa: E731
        elif args.policy == "scripted":
            driver = ScriptedDriver(geometry=env.world.config.ego.geometry)
            policy = lambda _: driver.act(env.snapshot, env.route, args.mode)  # noqa: E731
        total, event, steps = 0.0, None, 0
        with VideoWriter(args.out, fps=env.metadata["render_fps"]) as video:
            video.write(env.render())
            for steps in range(1, args.steps + 1):
                observation, reward, terminated, truncated, info = env.step(policy(observation))
                total += reward
                video.write(env.render())
                if terminated or truncated:
                    event = info["event"] or "end of route"
                    break
    finally:
        env.close()
    print(f"wrote {args.out}: {steps} steps, return {total:.1f}, ended by {event or 'step limit'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
