"""``planrl up``: a whole training run on this machine, one command: zenoh router, learner, N actors and an
evaluator as separate processes wired over zenoh on loopback, with one progress display.

    planrl up                                   # PlanRL/Town-v0, 1 actor x 2 envs, compact preset on a CPU
    planrl up --actors 4 --steps 2000000 --run-dir runs/try2
    planrl up --env-id tests.toy_envs:PlanRLTest/TargetReach-v0 --steps 30000   # a toy task: a minute

The services are the same programs that run on several machines (``planrl router|learner|actor|
evaluator``); their logs go to ``<run-dir>/logs``. An actor or the evaluator that dies is restarted;
when the learner has spent the step budget, the evaluator finishes the last checkpoints and the table
of results is printed. Ctrl-C (or SIGTERM) stops everything: each service gets SIGTERM, then, after a
grace period, its whole process group (env processes, SUMO) is killed, so nothing is left behind.
Run again with the same ``--run-dir`` to resume from the newest checkpoint.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from common.config import ConfigError
from common.wire import keys
from common.wire.codec import decode
from common.wire.schema import Heartbeat, WireError
from common.wire.session import WireConfig, open_session
from services.lifecycle import DEFAULT_ENV_ID, StopSignal
from services.results import format_table, query_results

GRACE_SECONDS = 15.0
MAX_RESTARTS = 5


@dataclasses.dataclass(frozen=True)
class UpConfig:
    """What ``planrl up`` starts (the services' own settings pass through --learner/--actor/--evaluator)."""

    run: str = "default"
    """Run name (zenoh keys planrl/<run>/...)."""
    run_dir: str = "runs/up"
    """Checkpoints, evaluation results, progress.csv, TensorBoard files and service logs."""
    env_id: str = DEFAULT_ENV_ID
    """gymnasium id of the env every service uses."""
    actors: int = 1
    """Actor processes (on 2 cores one actor already outruns the learner; add actors with cores)."""
    envs_per_actor: int = 2
    """Env processes per actor."""
    total_steps: int = 10_000_000
    """Env-step budget of the learner (paper: 10M)."""
    preset: str = "auto"
    """Preset of common/presets.py (env BEV, network, PPO): "compact" (96 px, for a CPU), "paper" (192 px,
    Roach's CNN and schedule), "small" (earlier CPU preset); "auto": paper where a GPU is, else compact."""
    evaluation_episodes: int = 4
    """Episodes per checkpoint in the evaluator (envs without route suites)."""
    evaluation_suite: str = "procedural_smoke"
    """Route suite of a PlanRL/... env's evaluator (common.sim.suites); the smoke suite's three short
    routes keep up with training on a laptop, "procedural_eval" (24 routes) is the real benchmark."""
    port: int = 7447
    """Loopback port of the zenoh router."""
    in_process_envs: bool = False
    """Step each actor's and the evaluator's envs inside their process (faster start; for tests)."""
    evaluation_wait_s: float = 300.0
    """After the budget is spent, how long to wait for the evaluator to finish [s]."""

    def __post_init__(self) -> None:
        if self.preset == "auto":
            import torch

            from common.presets import default_preset

            object.__setattr__(self, "preset", default_preset(torch.cuda.is_available()))
        from common.presets import get_preset

        get_preset(self.preset)
        for name in ("actors", "envs_per_actor", "total_steps", "evaluation_episodes"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be at least 1, got {getattr(self, name)}")
        if not 0 < self.port < 65536:
            raise ConfigError(f"port must be a TCP port, got {self.port}")
        keys.check_name("run name", self.run)

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"


def _toml(value: Any) -> str:
    """A TOML literal for --set (JSON's strings, numbers and booleans are TOML's too)."""
    return json.dumps(value)


def preset_overrides(preset: str, service: str = "learner", env_id: str = DEFAULT_ENV_ID) -> list[str]:
    from common.presets import service_overrides

    return service_overrides(preset, service, env_id)


def service_commands(config: UpConfig, extra: dict[str, list[str]]) -> dict[str, list[str]]:
    """name -> argv of every process ``up`` starts (router first)."""
    run_dir = Path(config.run_dir)
    base = [sys.executable, "-m", "services.cli"]
    wire = ["--run", config.run, "--mode", "client", "--connect", config.endpoint, "--exit-with-parent"]

    def settings(pairs: dict[str, Any], service: str, first: list[str] = ()) -> list[str]:
        overrides = [*first, *[f"{key}={_toml(value)}" for key, value in pairs.items()], *extra.get(service, [])]
        return [argument for override in overrides for argument in ("--set", override)]

    commands = {"router": [*base, "router", "--listen", config.endpoint, "--exit-with-parent"]}
    learner = {"env_id": config.env_id, "run_dir": str(run_dir), "total_steps": config.total_steps}
    commands["learner"] = [*base, "learner", *wire,
                           *settings(learner, "learner", preset_overrides(config.preset, "learner", config.env_id))]
    # On one machine actors and learner share the cores: each actor collects its share of the learner's
    # next update, then waits for the new weights instead of producing experience that would go stale.
    from common.presets import get_preset

    samples = get_preset(config.preset).ppo.samples_per_update
    for override in extra.get("learner", []):
        key, _, value = override.partition("=")
        if key.strip() == "ppo.samples_per_update" and value.strip().isdigit():
            samples = int(value)
    for index in range(config.actors):
        actor = {"actor_id": f"actor-{index}", "env_id": config.env_id, "num_envs": config.envs_per_actor,
                 "in_process": config.in_process_envs, "steps_per_version": -(-samples // config.actors)}
        commands[f"actor-{index}"] = [*base, "actor", *wire,
                                      *settings(actor, "actor", preset_overrides(config.preset, "actor", config.env_id))]
    evaluator = {"env_id": config.env_id, "results_dir": str(run_dir / "evaluation"),
                 "episodes": config.evaluation_episodes, "in_process": config.in_process_envs}
    if config.env_id.startswith("PlanRL/"):
        evaluator.update({"env.mode": "eval", "env.suite": config.evaluation_suite})
    commands["evaluator"] = [*base, "evaluator", *wire,
                             *settings(evaluator, "evaluator", preset_overrides(config.preset, "evaluator", config.env_id))]
    return commands


class Services:
    """The child processes, each the leader of its own process group (so Ctrl-C reaches only ``up``, and
    a service's env processes die with its group)."""

    def __init__(self, commands: dict[str, list[str]], log_dir: Path) -> None:
        self.commands = commands
        self.log_dir = log_dir
        self.processes: dict[str, subprocess.Popen] = {}
        self.restarts: dict[str, int] = {name: 0 for name in commands}
        log_dir.mkdir(parents=True, exist_ok=True)

    def start(self, name: str) -> None:
        with (self.log_dir / f"{name}.log").open("a") as log:
            self.processes[name] = subprocess.Popen(
                self.commands[name], stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                start_new_session=True,
            )

    def exited(self) -> dict[str, int]:
        return {name: p.returncode for name, p in self.processes.items() if p.poll() is not None}

    def stop(self, names: list[str]) -> None:
        """SIGTERM, a grace period, then SIGKILL to each whole process group; nothing survives."""
        for name in names:
            process = self.processes.get(name)
            if process is not None and process.poll() is None:
                process.terminate()
        deadline = time.monotonic() + GRACE_SECONDS
        for name in names:
            process = self.processes.get(name)
            if process is None:
                continue
            try:
                process.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
            try:
                os.killpg(process.pid, signal.SIGKILL)  # the service, if still there, and its env processes
            except (ProcessLookupError, PermissionError):
                pass
            process.wait()


class Progress:
    """Latest heartbeat per service, rendered as one tqdm bar over the learner's env steps (on a terminal;
    otherwise a line per new policy version, and every 30 s)."""

    def __init__(self, total_steps: int) -> None:
        from tqdm import tqdm

        self.latest: dict[str, Heartbeat] = {}
        self.interactive = sys.stderr.isatty()
        self.bar = tqdm(total=total_steps, unit="step", dynamic_ncols=True, smoothing=0.1, disable=not self.interactive)
        self._shown_version, self._shown_at = -1, time.monotonic()

    def on_sample(self, sample: Any) -> None:
        try:
            beat = decode(sample.payload.to_bytes(), Heartbeat)
        except WireError:
            return
        self.latest[f"{beat.service}/{beat.instance}"] = beat

    def render(self) -> None:
        learner = self.latest.get("learner/learner")
        evaluator = self.latest.get("evaluator/evaluator")
        if learner is None:
            return
        status = learner.status
        # Steps the learner holds for its next update count too: with thousands of steps per update, the
        # trained count alone would stand still for minutes.
        self.bar.n = int(status.get("env_steps", 0)) + int(status.get("pending_steps", 0))
        postfix = {"v": status.get("version"), "learner": status.get("phase"), "actors": status.get("actors"),
                   "ret": f"{float(status.get('episode_return', 0.0)):.2f}", "stale": status.get("stale_segments")}
        if evaluator is not None and int(evaluator.status.get("best_step", -1)) >= 0:
            postfix["best"] = f"{float(evaluator.status['best_score']):.2f}@{evaluator.status['best_step']}"
        if self.interactive:
            self.bar.set_postfix(postfix, refresh=False)
            self.bar.refresh()
        elif status.get("version") != self._shown_version or time.monotonic() - self._shown_at > 30:
            self._shown_version, self._shown_at = status.get("version"), time.monotonic()
            fields = "  ".join(f"{key} {value}" for key, value in postfix.items())
            print(f"env steps {self.bar.n}/{self.bar.total}  {fields}", file=sys.stderr, flush=True)

    def evaluator_idle_since(self, moment: float) -> bool:
        beat = self.latest.get("evaluator/evaluator")
        return beat is not None and beat.time > moment and int(beat.status.get("idle", 0)) == 1

    def close(self) -> None:
        self.bar.close()


def up(config: UpConfig, extra: dict[str, list[str]]) -> int:
    run_dir = Path(config.run_dir)
    services = Services(service_commands(config, extra), run_dir / "logs")
    stop = StopSignal()
    print(f"planrl up: run {config.run!r} in {run_dir}, router {config.endpoint}, logs in {run_dir / 'logs'}",
          file=sys.stderr)
    # Every child is started before this process opens its own zenoh session (never fork after zenoh.open).
    for name in services.commands:
        services.start(name)
    status = 0
    progress = Progress(config.total_steps)
    try:
        wire = WireConfig(run=config.run, mode="client", connect=(config.endpoint,), client_wait_s=30.0)
        with open_session(wire) as session:
            heartbeats = session.declare_subscriber(keys.heartbeats(config.run), progress.on_sample)
            learner_done_at = None
            while not stop.wait(0.5):
                progress.render()
                for name, code in services.exited().items():
                    if name == "learner" and learner_done_at is None:
                        learner_done_at = time.time()
                        status = code
                        if code != 0:
                            print(f"\nplanrl up: the learner exited with {code}; see its log", file=sys.stderr)
                    elif name == "router":
                        print(f"\nplanrl up: the router exited with {code}", file=sys.stderr)
                        stop.set("router exited")
                        status = status or 1
                    elif name != "learner" and services.restarts[name] < MAX_RESTARTS:
                        services.restarts[name] += 1
                        print(f"\nplanrl up: {name} exited with {code}; restarting", file=sys.stderr)
                        services.start(name)
                if learner_done_at is not None and (
                    status != 0
                    or progress.evaluator_idle_since(learner_done_at + 1.0)
                    or time.time() - learner_done_at > config.evaluation_wait_s
                ):
                    break
            progress.render()
            progress.close()
            if stop.is_set():
                print(f"\nplanrl up: stopping ({stop.reason})", file=sys.stderr)
            elif status != 0:
                print(f"planrl up: see {services.log_dir / 'learner.log'}", file=sys.stderr)
            else:
                print(format_table(query_results(session, config.run, timeout=5.0)))
            heartbeats.undeclare()
    finally:
        progress.close()
        order = [n for n in services.commands if n.startswith("actor")] + ["evaluator", "learner", "router"]
        services.stop(order)
    return 130 if stop.is_set() and stop.reason.startswith("SIG") else status


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="planrl up", description=__doc__.split("\n\n")[0])
    defaults = UpConfig()
    parser.add_argument("--run", default=defaults.run, help="run name (default: %(default)s)")
    parser.add_argument("--run-dir", default=defaults.run_dir, help="where everything is written (default: %(default)s)")
    parser.add_argument("--env-id", default=defaults.env_id, help="gymnasium env id (default: %(default)s)")
    parser.add_argument("--actors", type=int, default=defaults.actors, help="actor processes (default: %(default)s)")
    parser.add_argument("--envs-per-actor", type=int, default=defaults.envs_per_actor,
                        help="env processes per actor (default: %(default)s)")
    parser.add_argument("--steps", type=int, default=defaults.total_steps, help="env-step budget (default: 10M, the paper's)")
    parser.add_argument("--preset", default=defaults.preset,
                        help='"compact", "paper", "small" or "auto" (default: paper with a GPU, else compact)')
    parser.add_argument("--episodes", type=int, default=defaults.evaluation_episodes,
                        help="evaluation episodes per checkpoint (default: %(default)s)")
    parser.add_argument("--suite", default=defaults.evaluation_suite,
                        help="evaluation route suite of a PlanRL env (default: %(default)s)")
    parser.add_argument("--port", type=int, default=defaults.port, help="loopback port of the router (default: %(default)s)")
    parser.add_argument("--in-process-envs", action="store_true", help="no env processes: step envs inside each service")
    for service in ("learner", "actor", "evaluator"):
        parser.add_argument(f"--{service}", action="append", default=[], metavar="KEY=VALUE",
                            help=f"a setting of every {service} (see planrl {service} --help), e.g. "
                                 + {"learner": "ppo.epochs=2", "actor": "segment_length=64", "evaluator": "num_envs=4"}[service])
    args = parser.parse_args(argv)
    try:
        config = UpConfig(run=args.run, run_dir=args.run_dir, env_id=args.env_id, actors=args.actors,
                          envs_per_actor=args.envs_per_actor, total_steps=args.steps, preset=args.preset,
                          evaluation_episodes=args.episodes, evaluation_suite=args.suite, port=args.port, in_process_envs=args.in_process_envs)
    except (ConfigError, ValueError) as error:
        print(f"planrl up: {error}", file=sys.stderr)
        return 2
    return up(config, {"learner": args.learner, "actor": args.actor, "evaluator": args.evaluator})


if __name__ == "__main__":
    sys.exit(main())
