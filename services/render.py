"""planrl render: record one episode of the driving env as an MP4 or GIF (the paper's Fig. 3 view).

    planrl render --town grid_small --policy scripted --steps 300 --out episode.mp4
    planrl render --action-mode control --policy random --vehicles 40 --out random.gif
    planrl render --policy runs/x/checkpoints/latest.pt --out expert.mp4
    planrl render --suite nocrash_dense_Town02 --route 3 --policy scripted --out t02_3.mp4

The picture shows the BEV in colour, the planned trajectory in green and a caption above it (town, time,
speed), at least 576 px wide unless ``--scale`` says otherwise. ``--policy`` is scripted, random or a
checkpoint file (``--policy checkpoint --checkpoint FILE`` works too); a checkpoint drives in the action
mode it was trained in. With ``--suite`` the episode is that suite's route ``--route`` in evaluation mode (its town
and traffic; ``--town`` and the traffic counts are not used), recorded to its end (completed, timed out,
blocked or off route) unless ``--steps`` cuts it; on a town, 300 steps (30 s) unless ``--steps``.
"""

from __future__ import annotations

import argparse
import functools
import itertools
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from services.drivers import CARLA_DIR_VARIABLE, DriverError, add_driver_options, carla_dir, driver_env, is_carla_suite

TOWN_STEPS = 300
"""Steps recorded on a town (an endless training route) when --steps is not given: 30 s."""
PICTURE_PX = 576
"""Least picture width when --scale is not given: the paper's 192 px BEV x 3, the compact 96 px x 6."""


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="planrl render", description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("episode.mp4"), help="output file, .mp4 or .gif")
    parser.add_argument("--town", default="grid_small", help="town name (common.sim.sumo.towns) or map path")
    parser.add_argument("--suite", help="drive a route of this suite in evaluation mode instead of --town")
    parser.add_argument("--route", type=int, default=0, help="with --suite: the route's index (default 0)")
    parser.add_argument("--carla-dir", help=f"CARLA data for CARLA suites (default ${CARLA_DIR_VARIABLE}, else "
                                            "../shared/carla beside the checkout)")
    add_driver_options(parser, old_mode_alias=True)
    parser.add_argument("--policy", default="scripted",
                        help="who drives: scripted (the route-following script), random, a checkpoint file, or "
                             "'checkpoint' with --checkpoint")
    parser.add_argument("--checkpoint", type=Path, help="checkpoint file for --policy checkpoint")
    parser.add_argument("--steps", type=int,
                        help=f"most steps to record, 10 per second (default: a --suite route to its end, "
                             f"{TOWN_STEPS} on a town; a .gif holds every frame in memory, so use .mp4 for long ones)")
    parser.add_argument("--vehicles", type=int, default=30, help="NPC vehicles")
    parser.add_argument("--pedestrians", type=int, default=30, help="pedestrians")
    parser.add_argument("--seed", type=int, default=0, help="episode seed")
    parser.add_argument("--scale", type=int,
                        help=f"picture pixels per BEV pixel (default: at least {PICTURE_PX} px wide, 3 for 192 px, 6 for 96 px)")
    return parser


def _env_settings(args: argparse.Namespace) -> tuple[dict[str, Any], Any]:
    """(EnvConfig fields, the checkpoint or None) from the options; DriverError for bad ones."""
    if args.suite:
        place: dict[str, Any] = {"mode": "eval", "suite": args.suite, "route_index": args.route}
        if is_carla_suite(args.suite):
            data = carla_dir(args.carla_dir)
            if not data.is_dir():
                raise DriverError(f"suite {args.suite} needs the CARLA data folder, not found at {data}; give "
                                  f"--carla-dir DIR or set ${CARLA_DIR_VARIABLE}")
            place["carla_dir"] = str(data)
    else:
        place = {"towns": (args.town,), "vehicles": (args.vehicles, args.vehicles + 1),
                 "pedestrians": (args.pedestrians, args.pedestrians + 1)}
    if args.policy in ("scripted", "random"):
        return {**place, **driver_env(args, None)}, None
    from services.drivers import read_checkpoint

    checkpoint = read_checkpoint(args.checkpoint if args.policy == "checkpoint" else args.policy)
    return {**checkpoint.env, **place, **driver_env(args, checkpoint.env, str(checkpoint.path))}, checkpoint


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.out.suffix.lower() not in (".mp4", ".gif"):
        print(f"planrl render: --out must end in .mp4 or .gif, got {args.out}", file=sys.stderr)
        return 2
    if args.policy == "checkpoint" and args.checkpoint is None:
        print("planrl render: --policy checkpoint needs --checkpoint PATH", file=sys.stderr)
        return 2
    if args.scale is not None and args.scale < 1:
        print(f"planrl render: --scale must be a positive integer, got {args.scale}", file=sys.stderr)
        return 2
    if args.steps is not None and args.steps < 1:
        print(f"planrl render: --steps must be a positive integer, got {args.steps}", file=sys.stderr)
        return 2

    from common.config import from_dict
    from common.sim.env import EnvConfig, PlanRLEnv
    from common.sim.render import VideoWriter
    from common.sim.routes import RouteError
    from common.sim.scripted import ScriptedDriver
    from common.sim.sumo.towns import TownError
    from common.sim.sumo.world import WorldError

    try:
        settings, checkpoint = _env_settings(args)
        config = from_dict(EnvConfig, settings)
    except (DriverError, ValueError) as error:
        print(f"planrl render: {error}", file=sys.stderr)
        return 2
    env = PlanRLEnv(config, render_mode="rgb_array")
    env.render_scale = args.scale or -(-PICTURE_PX // config.bev.size_px)
    limit = args.steps or (None if args.suite else TOWN_STEPS)
    try:
        try:
            observation, _ = env.reset(seed=args.seed)
            env.action_space.seed(args.seed)
            if checkpoint is not None:
                import torch

                from services.drivers import load_checkpoint_policy

                torch.manual_seed(args.seed)
                network = load_checkpoint_policy(checkpoint, env.observation_space, env.action_space)
                policy = functools.partial(network.act_one, deterministic=not args.sample)
        except (WorldError, RouteError, TownError, ValueError, OSError) as error:
            print(f"planrl render: {error}", file=sys.stderr)
            return 2
        if args.policy == "random":
            policy = lambda _: env.action_space.sample()  # noqa: E731
        elif args.policy == "scripted":
            driver = ScriptedDriver(geometry=env.ego_geometry)
            policy = lambda _: driver.act(env.snapshot, env.route, config.action_mode)  # noqa: E731
        total, event, steps = 0.0, None, 0
        with VideoWriter(args.out, fps=env.metadata["render_fps"]) as video:
            video.write(env.render())
            for steps in itertools.count(1) if limit is None else range(1, limit + 1):
                observation, reward, terminated, truncated, info = env.step(policy(observation))
                total += reward
                video.write(env.render())
                if terminated or truncated:
                    event = info["event"] or getattr(info.get("route_record"), "ended_by", "") or "end of route"
                    break
    finally:
        env.close()
    print(f"wrote {args.out}: {steps} steps, return {total:.1f}, ended by {event or 'step limit'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
