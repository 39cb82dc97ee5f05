"""``planrl up``: a whole training run on this machine, one command: zenoh router, learner, N actors and an
evaluator as separate processes wired over zenoh on loopback, with one progress display.

    planrl up                                   # PlanRL/Town-v0, 1 actor x 2 envs, compact preset on a CPU
    planrl up --actors 4 --steps 2000000 --run-dir runs/try2
    planrl up --env-id tests.toy_envs:PlanRLTest/TargetReach-v0 --steps 30000   # a toy task: a minute

The services are the same programs that run on several machines (``planrl router|learner|actor|
evaluator``); their logs go to ``<run-dir>/logs``. A service that crashes is restarted (the learner resumes from its
newest checkpoint; services/supervisor.py says how often); one that refuses its settings stops the run
with its message on the terminal. When the learner has spent the step budget, the evaluator finishes the last checkpoints and the table
of results is printed. Ctrl-C (or SIGTERM) stops everything: each service gets SIGTERM, then, after a
grace period, its whole process group (env processes, SUMO) is killed, so nothing is left behind.
Run again with the same ``--run-dir`` to resume from the newest checkpoint.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

from common.config import ConfigError
from common.results import format_table
from common.wire import keys
from common.wire.session import WireConfig, open_session
from services.lifecycle import DEFAULT_ENV_ID, EXIT_CONFIG, StopSignal, check_folder
from services.progress import Progress
from services.results import query_results
from services.supervisor import Exit, RestartPolicy, Services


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
    evaluation_suite: str = "procedural_eval"
    """Route suite of a PlanRL/... env's evaluator (common.sim.suites): the 24 routes of varied difficulty
    of "procedural_eval" by default; three scored routes (0 or 93 each, as "procedural_smoke" gave) say
    nothing about which checkpoint is best."""
    evaluation_every: int = 100_000
    """Env steps between scored checkpoints (EvaluatorConfig.eval_every): on 2 cores one procedural_eval
    score takes minutes, a compact checkpoint comes every ~10k steps."""
    evaluation_sampled: bool = True
    """Score each checkpoint by sampled actions too, beside the distributions' mode that picks the best."""
    port: int = 7447
    """Loopback port of the zenoh router."""
    in_process_envs: bool = False
    """Step each actor's and the evaluator's envs inside their process (faster start; for tests)."""
    evaluation_wait_s: float = 300.0
    """After the budget is spent, how long to wait for the evaluator to finish [s]."""
    max_restarts: int = 5
    """Restarts of one crashed service allowed within restart_window_s; one more crash stops the run."""
    restart_window_s: float = 600.0
    """Window of max_restarts [s]."""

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
        if self.evaluation_every < 0:
            raise ConfigError(f"evaluation_every must be 0 or more env steps, got {self.evaluation_every}")
        if not 0 < self.port < 65536:
            raise ConfigError(f"port must be a TCP port, got {self.port}")
        keys.check_name("run name", self.run)
        if self.max_restarts < 0 or self.restart_window_s <= 0:
            raise ConfigError("max_restarts must not be negative and restart_window_s must be positive")
        check_folder("--run-dir", self.run_dir)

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
                 "episodes": config.evaluation_episodes, "in_process": config.in_process_envs,
                 "eval_every": config.evaluation_every, "sampled": config.evaluation_sampled}
    if config.env_id.startswith("PlanRL/"):
        evaluator.update({"env.mode": "eval", "env.suite": config.evaluation_suite})
    commands["evaluator"] = [*base, "evaluator", *wire,
                             *settings(evaluator, "evaluator", preset_overrides(config.preset, "evaluator", config.env_id))]
    return commands


def up(config: UpConfig, extra: dict[str, list[str]]) -> int:
    run_dir = Path(config.run_dir)
    policy = RestartPolicy(config.max_restarts, config.restart_window_s)
    services = Services(service_commands(config, extra), run_dir / "logs", policy)
    stop = StopSignal()
    print(f"planrl up: run {config.run!r} in {run_dir}, router {config.endpoint}, logs in {run_dir / 'logs'}",
          file=sys.stderr)
    # Every child is started before this process opens its own zenoh session (never fork after zenoh.open).
    # Restarts later fork from a process with a zenoh session, but subprocess execs at once: no zenoh
    # code runs in the forked child.
    for name in services.commands:
        services.start(name)
    status = 0
    progress = Progress(config.total_steps)
    try:
        wire = WireConfig(run=config.run, mode="client", connect=(config.endpoint,), client_wait_s=30.0)
        with open_session(wire) as session:
            alive = session.liveliness().declare_subscriber(keys.alive_everything(config.run), progress.on_alive,
                                                            history=True)
            heartbeats = session.declare_subscriber(keys.heartbeats(config.run), progress.on_sample)
            learner_done_at = None
            while not stop.wait(0.5):
                progress.render()
                for gone in services.poll():
                    status = _on_exit(gone, services, progress, stop, status)
                    if gone.name == "learner" and gone.verdict == "done":
                        learner_done_at = time.time()
                if stop.is_set():
                    break
                if learner_done_at is not None and (
                    progress.evaluator_idle_since(learner_done_at + 1.0)
                    or time.time() - learner_done_at > config.evaluation_wait_s
                ):
                    break
            progress.render()
            progress.close()
            if stop.is_set() and status == 0:
                print(f"\nplanrl up: stopping ({stop.reason})", file=sys.stderr)
            elif status == 0:
                print(format_table(query_results(session, config.run, timeout=5.0)))
            heartbeats.undeclare()
            alive.undeclare()
    finally:
        progress.close()
        # The router goes last: a service still opening its session when told to stop needs it to finish.
        services.stop([n for n in services.commands if n != "router"])
        services.stop(["router"])
    if status:
        return status
    return 130 if stop.is_set() and stop.reason.startswith("SIG") else 0


def _on_exit(gone: Exit, services: Services, progress: Progress, stop: StopSignal, status: int) -> int:
    """Say what happened to a child that exited, restart or stop the run; the run's exit status so far."""
    log = services.log_path(gone.name)
    if gone.name == "learner" and gone.verdict == "done":
        return status
    if gone.name == "router":
        progress.say(f"planrl up: the router {gone.describe()}; stopping\n{services.log_tail(gone.name)}")
        stop.set("router exited")
        return status or 1
    if gone.verdict == "done":  # an actor or the evaluator stopped from outside: it is still needed
        progress.say(f"planrl up: {gone.name} {gone.describe()}; starting it again")
        services.restart_now(gone.name)
        return status
    if gone.verdict == "refused":
        what = "refused its settings" if gone.code == EXIT_CONFIG else "stopped on a fault a restart would not fix"
        progress.say(f"planrl up: {gone.name} {what}; stopping the run. From {log}:\n{services.log_tail(gone.name)}")
        stop.set(f"{gone.name} exited with {gone.code}")
        return gone.code
    if gone.verdict == "gave up":
        window = services.policy.window_s
        progress.say(f"planrl up: {gone.name} {gone.describe()}, its {gone.crashes}th death within {window:.0f} s; "
                     f"giving up and stopping the run. From {log}:\n{services.log_tail(gone.name)}")
        stop.set(f"{gone.name} gave up")
        return 1
    progress.say(f"planrl up: {gone.name} {gone.describe()} (death {gone.crashes} within "
                 f"{services.policy.window_s:.0f} s, {services.policy.max_restarts} restarts allowed); "
                 f"restarting in {gone.restart_in:.0f} s; see {log}")
    return status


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
    parser.add_argument("--eval-every", type=int, default=defaults.evaluation_every,
                        help="env steps between scored checkpoints; behind the learner the evaluator scores the "
                             "newest first, then fills gaps (default: %(default)s; 0: every checkpoint)")
    parser.add_argument("--no-sampled", action="store_true",
                        help="score checkpoints by the distributions' mode only, not by sampled actions too")
    parser.add_argument("--port", type=int, default=defaults.port, help="loopback port of the router (default: %(default)s)")
    parser.add_argument("--max-restarts", type=int, default=defaults.max_restarts,
                        help="restarts of a crashed service within --restart-window (default: %(default)s)")
    parser.add_argument("--restart-window", type=float, default=defaults.restart_window_s,
                        help="window of --max-restarts [s] (default: %(default)s)")
    parser.add_argument("--in-process-envs", action="store_true", help="no env processes: step envs inside each service")
    parser.add_argument("--env", action="append", default=[], metavar="KEY=VALUE",
                        help='an env setting of every service, e.g. action_mode="control": actors act with it, the '
                             "learner records it in each checkpoint, the evaluator scores in it")
    for service in ("learner", "actor", "evaluator"):
        parser.add_argument(f"--{service}", action="append", default=[], metavar="KEY=VALUE",
                            help=f"a setting of every {service} (see planrl {service} --help), e.g. "
                                 + {"learner": "ppo.epochs=2", "actor": "segment_length=64", "evaluator": "num_envs=4"}[service])
    args = parser.parse_args(argv)
    try:
        config = UpConfig(run=args.run, run_dir=args.run_dir, env_id=args.env_id, actors=args.actors,
                          envs_per_actor=args.envs_per_actor, total_steps=args.steps, preset=args.preset,
                          evaluation_episodes=args.episodes, evaluation_suite=args.suite,
                          evaluation_every=args.eval_every, evaluation_sampled=not args.no_sampled,
                          port=args.port, in_process_envs=args.in_process_envs,
                          max_restarts=args.max_restarts, restart_window_s=args.restart_window)
    except (ConfigError, ValueError) as error:
        print(f"planrl up: {error}", file=sys.stderr)
        return 2
    try:
        return up(config, service_settings(args.env, learner=args.learner, actor=args.actor, evaluator=args.evaluator))
    except KeyboardInterrupt:  # a second Ctrl-C while stopping; the services die with this process
        print("\nplanrl up: interrupted again; stopped at once (the newest checkpoint is kept)", file=sys.stderr)
        return 130


def service_settings(env: list[str], **own: list[str]) -> dict[str, list[str]]:
    """Each service's ``--set`` overrides: the shared env settings first, then its own. An action mode given
    to the actors alone would leave the learner's checkpoints and the evaluator in the default plan mode."""
    shared = [f"env.{setting.strip()}" for setting in env]
    return {service: [*shared, *settings] for service, settings in own.items()}


if __name__ == "__main__":
    sys.exit(main())
