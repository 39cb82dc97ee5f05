"""``planrl up``: a whole training run on this machine, one command: zenoh router, learner, N actors and an
evaluator as separate processes wired over zenoh on loopback, with one progress display.

    planrl up                                   # PlanRL/Town-v0, 1 actor x 2 envs, compact preset on a CPU
    planrl up --actors 4 --steps 2000000 --run-dir runs/try2
    planrl up --config run.toml --set ppo.epochs=4
    planrl up --env-id tests.toy_envs:PlanRLTest/TargetReach-v0 --steps 30000   # a toy task: a minute

The run's settings are one RunConfig (common/run_config.py): a TOML file (``--config``), then the options
(made from RunConfig's fields), then ``--set``, over the preset's, checked once before anything starts. The
effective settings go to ``<run-dir>/run.toml`` once the learner has accepted them (it refuses to resume
checkpoints trained with other settings); run again with the same ``--run-dir`` to resume from the
newest checkpoint, with that file under any new options. A resumed run may change its budget, processes
or evaluation, not its env, preset, network or PPO settings: up refuses, naming them. Each service gets its
own typed config built from the run's, as ``<run-dir>/services/<name>.toml`` (``--config``), and the
learner records the run's settings in every checkpoint.

One run folder holds one run: a second ``planrl up`` on it is refused, naming the one running
(services/run_lock.py).

The services are the same programs that run on several machines (``planrl router|learner|actor|
evaluator``); their logs go to ``<run-dir>/logs``. A service that crashes is restarted (the learner resumes
from its newest checkpoint; services/supervisor.py says how often), the router too (zenoh clients
reconnect); so is one that hangs: a service that sent heartbeats and then none for
``restarts.heartbeat_timeout_s`` is said to be silent, killed and restarted. One that refuses its settings
stops the run with its message on the terminal. A full log disk is said once. When the learner has spent
the step budget, the evaluator finishes the last checkpoints and the table of results is printed. Ctrl-C
(or SIGTERM) stops everything: each service gets SIGTERM, then, after a grace period, its whole process
group (env processes, SUMO) is killed, so nothing is left behind.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Any

from common.atomic_file import write_atomically
from common.cli_options import add_options, given_overrides
from common.config import ConfigError, from_dict, read_file, to_dict, to_toml, toml_value
from common.env_id import missing_env
from common.presets import merged
from common.results import format_table
from common.run_config import RunConfig
from common.wire import keys
from common.wire.session import WireConfig, open_session
from services.actor.config import ActorConfig
from services.evaluator.config import EvaluatorConfig
from services.learner.config import LearnerConfig
from services.lifecycle import EXIT_CONFIG, StopSignal, check_folder
from services.progress import Progress
from services.results import query_results
from services.run_lock import RunLock
from services.supervisor import LOW_SPACE, Exit, RestartPolicy, Services, log_space


RUN_FILE = "run.toml"
"""The run's effective settings, in its run dir: written once the learner accepted them, read again when the
run resumes."""
EVALUATOR_NICENESS = 10
"""The evaluator's nice value where the machine has no cores to spare: it then scores in the time the
actors and learner leave, instead of taking a core from them (a newcomer's evaluator used 3x the CPU of the
actor's env processes in the first minutes)."""
SPARE_CORES = 8
"""Machines with fewer cores than this run the evaluator niced and the learner on LEARNER_THREADS."""
LEARNER_THREADS = 1
"""The learner's torch threads where it shares few cores with the actors' env processes: one thread of
two that is preempted stalls the other at every op, and on 2 busy cores two threads ran the update 4-8x
slower than one (``python -m benchmarks.bench_up --presets compact --set learner.torch_threads=1``:
265 learned env steps/s against 100 with torch's 2 threads, same session)."""


def load_run_config(path: str | Path | None, overrides: list[str]) -> RunConfig:
    """The run's settings: the file and the overrides, laid over the run dir's run.toml when it has one.
    ConfigError when that would change what a resumed run cannot change (FIXED) or a service refuses its part."""
    config = RunConfig.load(path, overrides)
    check_folder("--run-dir", config.run_dir)
    saved_path = Path(config.run_dir) / RUN_FILE
    if saved_path.is_file():
        try:
            saved = RunConfig.load(saved_path)
        except ConfigError as error:
            raise ConfigError(f"{saved_path}: {error}") from None
        # The folder it was read from is the run dir, even where run.toml came along from another one.
        config = RunConfig.load(path, [*overrides, f"run_dir={toml_value(config.run_dir)}"], under=read_file(saved_path))
        changed = config.changed_from(saved)
        if changed:
            raise ConfigError(f"{config.run_dir} was started with other settings ({'; '.join(changed)}); its "
                              f"checkpoints hold a network trained with those: drop the changes, or use a new --run-dir")
    starts_afresh = not any((Path(config.run_dir) / "checkpoints").glob("checkpoint_*.pt"))
    if config.init_from and starts_afresh and not Path(config.init_from).is_file():
        raise ConfigError(f"init_from: {config.init_from} is not a file")
    service_configs(config)
    return config


def service_configs(run: RunConfig) -> dict[str, Any]:
    """name -> the typed config of each service of the run (the router has none); ConfigError from the
    first service that refuses its part, so nothing starts with a setting one service would refuse."""
    run_dir = Path(run.run_dir)
    # Typed parts go in as they are: from_dict takes a dataclass value without a round trip through a table.
    shared = {"env": run.env}
    # The learner refuses rollouts longer than the actors make.
    segment_length = run.actor.get("segment_length", ActorConfig.__dataclass_fields__["segment_length"].default)
    own = {**shared, "run_dir": str(run_dir), "total_steps": run.total_steps, "init_from": run.init_from,
           "policy": run.policy, "ppo": run.ppo, "preset": run.preset, "run_config": to_dict(run),
           "segment_length": segment_length, "torch_threads": LEARNER_THREADS if _few_cores() else 0}
    learner = from_dict(LearnerConfig, merged(own, run.learner), where="learner")
    configs: dict[str, Any] = {"learner": learner}
    # On one machine actors and learner share the cores: each actor collects its share of the learner's
    # next update and one more (shares_ahead) while the learner updates, then waits for new weights instead
    # of producing experience that would go stale. The share is the update divided among the actors alive
    # at the time, so one that hangs or dies costs no stall.
    share = -(-learner.ppo.samples_per_update // run.topology.actors)
    for index in range(run.topology.actors):
        actor = {**shared, "actor_id": f"actor-{index}", "num_envs": run.topology.envs_per_actor,
                 "egos_per_env": run.topology.egos_per_env,
                 "in_process": run.topology.in_process_envs, "steps_per_version": share,
                 "samples_per_update": learner.ppo.samples_per_update, "policy": run.policy}
        configs[f"actor-{index}"] = from_dict(ActorConfig, merged(actor, run.actor), where="actor")
    evaluation = run.evaluation
    env = run.env.with_settings({"mode": "eval", "suite": evaluation.suite}) if run.env.planrl else run.env
    evaluator = {**shared, "env": env, "results_dir": str(run_dir / "evaluation"), "episodes": evaluation.episodes,
                 "in_process": run.topology.in_process_envs, "eval_every": evaluation.every,
                 "total_steps": run.total_steps, "sampled": evaluation.sampled,
                 "niceness": EVALUATOR_NICENESS if _few_cores() else 0}
    configs["evaluator"] = from_dict(EvaluatorConfig, merged(evaluator, run.evaluator), where="evaluator")
    for index in range(evaluation.helpers):
        helper = {**evaluator, "role": "helper", "evaluator_id": f"helper-{index}"}
        configs[f"evaluator-helper-{index}"] = from_dict(EvaluatorConfig, merged(helper, run.evaluator),
                                                         where="evaluator helper")
    return configs


def _few_cores() -> bool:
    return (os.cpu_count() or 1) < SPARE_CORES


def write_run(run: RunConfig) -> dict[str, Path]:
    """run.toml and each service's config file; name -> its file (``write_service_files``)."""
    files = write_service_files(run)
    save_run_file(run)
    return files


def save_run_file(run: RunConfig) -> None:
    """``<run_dir>/run.toml``, written atomically: what a resumed run reads again."""
    _write_toml(Path(run.run_dir) / RUN_FILE, to_dict(run))


def write_service_files(run: RunConfig) -> dict[str, Path]:
    """Each service's config file (``<run_dir>/services/<name>.toml``), each written atomically; name -> its
    file. The wire settings up gives as flags stay off the files; files of services this run no longer has
    (an earlier run with more actors) are deleted."""
    folder = Path(run.run_dir) / "services"
    folder.mkdir(parents=True, exist_ok=True)
    files = {}
    for name, config in service_configs(run).items():
        files[name] = folder / f"{name}.toml"
        own_wire = getattr(run, name.split("-")[0]).get("wire")
        _write_toml(files[name], {k: v for k, v in to_dict(config).items() if k != "wire"}
                    | ({"wire": own_wire} if own_wire else {}))
    for old in set(folder.glob("*.toml")) - set(files.values()):
        old.unlink()
    return files


def _write_toml(path: Path, data: dict[str, Any]) -> None:
    text = to_toml(data).encode()
    write_atomically(path, lambda stream: stream.write(text))


def service_commands(run: RunConfig, files: dict[str, Path]) -> dict[str, list[str]]:
    """name -> argv of every process ``up`` starts (router first)."""
    base = [sys.executable, "-m", "services.cli"]
    wire = ["--run", run.run, "--mode", "client", "--connect", run.endpoint, "--exit-with-parent"]
    commands = {"router": [*base, "router", "--listen", run.endpoint, "--exit-with-parent"]}
    for name, path in files.items():
        commands[name] = [*base, name.split("-")[0], *wire, "--config", str(path)]
    return commands


def heartbeat_instances(run: RunConfig) -> dict[str, str]:
    """Service name -> the "<service>/<instance>" its heartbeats name (the router sends none)."""
    instances = {}
    for name, config in service_configs(run).items():
        kind = name.split("-")[0]
        instances[name] = f"{kind}/{getattr(config, f'{kind}_id')}"
    return instances


def up(config: RunConfig) -> int:
    run_dir = Path(config.run_dir)
    policy = RestartPolicy(config.restarts.max_restarts, config.restarts.window_s)
    services = Services(service_commands(config, write_service_files(config)), run_dir / "logs", policy)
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
    instances = heartbeat_instances(config)
    watch = Watch(services, progress, instances, config.restarts.heartbeat_timeout_s)
    try:
        wire = WireConfig(run=config.run, mode="client", connect=(config.endpoint,), client_wait_s=30.0)
        with open_session(wire) as session:
            alive = session.liveliness().declare_subscriber(keys.alive_everything(config.run), progress.on_alive,
                                                            history=True)
            heartbeats = session.declare_subscriber(keys.heartbeats(config.run), progress.on_sample)
            learner_done_at = None
            run_saved = False
            while not stop.wait(0.5):
                progress.render()
                for gone in services.poll():
                    status = _on_exit(gone, services, progress, stop, status)
                    if gone.name == "learner" and gone.verdict == "done":
                        learner_done_at = time.time()
                if stop.is_set():
                    break
                if not run_saved and (progress.has_joined(instances["learner"]) or learner_done_at is not None):
                    run_saved = _save_accepted(config, progress)  # the learner resumed (or started) with them
                watch.check()
                if learner_done_at is not None and (
                    progress.evaluator_idle_since(learner_done_at + 1.0)
                    or time.time() - learner_done_at > config.evaluation.wait_s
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


class Watch:
    """What up checks each turn besides exits: services gone silent (hung) and a full log disk."""

    def __init__(self, services: Services, progress: Progress, instances: dict[str, str], timeout_s: float) -> None:
        self.services, self.progress, self.instances, self.timeout_s = services, progress, instances, timeout_s
        self._log_full = False
        self._space_checked = 0.0

    def check(self) -> None:
        self._silent_services()
        if time.monotonic() - self._space_checked > 2.0:
            self._space_checked = time.monotonic()
            self._log_space()

    def _silent_services(self) -> None:
        """Say which services are quiet on the bar; kill (to restart) one quiet past the timeout. Only a
        service that has sent a heartbeat since it (re)started is judged: starting may take long."""
        if self.timeout_s <= 0:
            return
        now, silent = time.monotonic(), {}
        for name, instance in self.instances.items():
            heard = self.progress.last_heard(instance)
            if name not in self.services.processes or heard is None or heard < self.services.started_at[name]:
                continue
            quiet = now - heard
            if quiet > min(10.0, self.timeout_s / 2):
                silent[name] = quiet
            if quiet > self.timeout_s:
                message = (f"planrl up: {name} sent no heartbeat for {quiet:.0f} s (hung or stopped?); killing it "
                           f"to restart it")
                self.progress.say(message)
                _append(self.services.log_path(name), message)
                self.services.kill_hung(name)
        self.progress.silent = silent

    def _log_space(self) -> None:
        free = log_space(self.services.log_dir)
        if free < LOW_SPACE and not self._log_full:
            self.progress.say(f"planrl up: the disk of {self.services.log_dir} is full ({free} bytes free): the "
                              f"services' log lines are lost until space is freed")
        elif free >= LOW_SPACE and self._log_full:
            self.progress.say(f"planrl up: {self.services.log_dir} has space again; log lines are kept")
        self._log_full = free < LOW_SPACE


def _save_accepted(config: RunConfig, progress: Progress) -> bool:
    """run.toml of a run the learner accepted; True once written (a full disk is said, and the run goes on)."""
    try:
        save_run_file(config)
    except OSError as error:
        progress.say(f"planrl up: {Path(config.run_dir) / RUN_FILE} not written ({error.strerror or error}); a "
                     f"resumed run takes its settings from the options alone")
    return True


def _append(path: Path, line: str) -> None:
    try:
        with path.open("a") as stream:
            stream.write(f"{time.strftime('%H:%M:%S')} {line}\n")
    except OSError:
        pass  # a full log disk is said on the terminal


def _on_exit(gone: Exit, services: Services, progress: Progress, stop: StopSignal, status: int) -> int:
    """Say what happened to a child that exited, restart or stop the run; the run's exit status so far."""
    log = services.log_path(gone.name)
    if gone.name == "learner" and gone.verdict == "done":
        return status
    if gone.verdict == "done":  # the router, an actor or the evaluator stopped from outside: still needed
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
    parser.add_argument("--config", type=Path, help="TOML file of the run's settings (common/run_config.py); "
                        "a resumed run's <run-dir>/run.toml lies under it, options and --set over it")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a setting, e.g. ppo.epochs=2 or topology.actors=4 (after the options)")
    add_options(parser, RunConfig)
    args = parser.parse_args(argv)
    try:
        config = load_run_config(args.config, [*given_overrides(args), *args.set])
        # Every service makes the env at start: one that cannot be found would crash them all, restart by restart.
        missing = missing_env(config.env.id)
        if missing:
            raise ConfigError(missing)
        lock = RunLock(config.run_dir, f"router {config.endpoint}")
        lock.acquire()
    except ConfigError as error:
        print(f"planrl up: {error}", file=sys.stderr)
        return 2
    try:
        return up(config)
    except KeyboardInterrupt:  # a second Ctrl-C while stopping; the services die with this process
        print("\nplanrl up: interrupted again; stopped at once (the newest checkpoint is kept)", file=sys.stderr)
        return 130
    finally:
        lock.release()


if __name__ == "__main__":
    sys.exit(main())
