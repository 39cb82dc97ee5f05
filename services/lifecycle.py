"""The process shell every service shares: stop on a signal or when the parent dies (StopSignal, from
common/stop.py), named phase timings, alive peers by liveliness, and periodic heartbeats. No algorithm here."""

from __future__ import annotations

import argparse
import collections
import contextlib
import dataclasses
import logging
import math
import numbers
import threading
import time
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import zenoh

from common.config import ConfigError, apply_overrides, from_dict, read_file, to_dict
from common.stop import StopSignal
from common.wire import keys
from common.wire.codec import encode
from common.wire.schema import Heartbeat, WireError
from common.wire.session import declare_publisher


EXIT_CONFIG = 2
"""Exit status of a service that refused its settings: a restart would refuse them again."""
EXIT_FATAL = 3
"""Exit status of a service that stopped on a fault a restart would meet again (it said which)."""


def check_folder(kind: str, path: str | Path) -> None:
    """ConfigError unless ``path`` is a folder or can become one (no file in the way, on it or above it)."""
    for part in (Path(path), *Path(path).parents):
        if part.exists():
            if not part.is_dir():
                what = "is a file" if part == Path(path) else f"is inside {part}, which is a file"
                raise ConfigError(f"{kind} {path}: {what}, not a folder")
            return


class PhaseTimer:
    """Accumulated wall time per named phase of a service loop: ``with timer.phase("update"): ...``."""

    def __init__(self) -> None:
        self.seconds: collections.Counter[str] = collections.Counter()
        self.counts: collections.Counter[str] = collections.Counter()

    @contextlib.contextmanager
    def phase(self, name: str) -> Iterator[None]:
        started = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] += time.perf_counter() - started
            self.counts[name] += 1

    def mean_ms(self) -> dict[str, float]:
        return {f"ms/{name}": 1000 * self.seconds[name] / self.counts[name] for name in self.seconds}


class AlivePeers:
    """Instances of one service currently holding a liveliness token (history: those alive before us too)."""

    def __init__(self, session: zenoh.Session, run: str, service: str) -> None:
        self._alive: set[str] = set()
        self._lock = threading.Lock()
        self.joins = 0
        self._subscriber = session.liveliness().declare_subscriber(
            keys.alive_all(run, service), self._on_change, history=True
        )

    def _on_change(self, sample: zenoh.Sample) -> None:
        instance = keys.instance_of(sample.key_expr)
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(instance)
                self.joins += 1
            else:
                self._alive.discard(instance)

    def names(self) -> list[str]:
        with self._lock:
            return sorted(self._alive)

    def __len__(self) -> int:
        with self._lock:
            return len(self._alive)

    def undeclare(self) -> None:
        self._subscriber.undeclare()


class Heartbeats:
    """Publishes this service's Heartbeat at most every ``period`` seconds (DROP: fan-out, never stalls)."""

    def __init__(self, session: zenoh.Session, run: str, service: str, instance: str, period: float = 1.0) -> None:
        self.service, self.instance, self.period = service, instance, period
        self._publisher = declare_publisher(session, keys.heartbeat(run, service, instance), "heartbeat")
        self._last = 0.0
        self._unencodable = False

    def beat(self, status: dict[str, float | int | str], force: bool = False) -> None:
        """Publish ``status``; never raises: a figure that is not a finite number goes as text (an extreme
        episode return must not crash the service that reports it), and one that does not encode at
        all is left out, said once in the log."""
        now = time.time()
        if force or now - self._last >= self.period:
            self._last = now
            sane = {name: _reportable(value) for name, value in status.items()}
            try:
                payload = encode(Heartbeat(self.service, self.instance, now, sane))
            except (WireError, TypeError, ValueError, OverflowError) as error:
                if not self._unencodable:
                    logging.getLogger("planrl.heartbeat").warning("heartbeat not sent (%s); further ones that "
                                                                   "fail are not logged", error)
                self._unencodable = True
                return
            self._publisher.put(payload)

    @contextlib.contextmanager
    def in_background(self, status: Callable[[], dict[str, float | int | str]]) -> Iterator[None]:
        """Beat every period from a thread while the block runs, so a minutes-long step (a PPO update)
        still shows the service alive and what it is doing."""
        done = threading.Event()

        def loop() -> None:
            while not done.wait(self.period):
                self.beat(status(), force=True)

        thread = threading.Thread(target=loop, name=f"{self.service}-heartbeat", daemon=True)
        thread.start()
        try:
            yield
        finally:
            done.set()
            thread.join()


def _reportable(value: object) -> object:
    """A heartbeat figure as it can travel: numbers that are not finite, or too large for msgpack's 64 bits,
    as text ("inf", "nan"); anything else as it is."""
    if isinstance(value, (bool, str)):
        return value
    if isinstance(value, numbers.Integral) and not -2**63 <= int(value) < 2**64:
        return str(value)
    if isinstance(value, numbers.Real) and not math.isfinite(float(value)):
        return str(value)
    return value


def configure_logging(verbose: bool = False) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
        datefmt="%H:%M:%S",
    )


C = TypeVar("C")


def add_service_arguments(parser: argparse.ArgumentParser) -> None:
    """The options every service shares: config file, overrides, and the zenoh flags (wire.* settings)."""
    parser.add_argument("--config", type=Path, help="TOML file with this service's settings and a [wire] table")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a setting, e.g. num_envs=4 or wire.run=try2")
    parser.add_argument("--run", help="run name; every zenoh key is under planrl/<run>/ (wire.run)")
    parser.add_argument("--mode", choices=("peer", "client"), help="zenoh mode (wire.mode, default peer)")
    parser.add_argument("--listen", action="append", metavar="ENDPOINT",
                        help="zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable; wire.listen)")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT",
                        help="zenoh endpoint to connect to, e.g. tcp/router-host:7447 (repeatable; wire.connect)")
    parser.add_argument("--exit-with-parent", action="store_true", help="stop when the parent process exits (planrl up)")
    parser.add_argument("--verbose", action="store_true", help="debug logging")


def load_service_config(cls: type[C], args: argparse.Namespace) -> C:
    """``cls`` from the TOML file, then ``--set``, then the zenoh flags; ConfigError names what is wrong."""
    data = apply_overrides(read_file(args.config) if args.config is not None else {}, args.set)
    wire = data.setdefault("wire", {})
    for flag in ("run", "mode", "listen", "connect"):
        value = getattr(args, flag)
        if value is not None:
            wire[flag] = value
    return from_dict(cls, data)


def settings_line(config: Any) -> str:
    """The top-level scalar settings on one line, for the start-up log."""
    scalars = [
        f"{f.name}={getattr(config, f.name)!r}"
        for f in dataclasses.fields(config)
        if not dataclasses.is_dataclass(getattr(config, f.name))
    ]
    scalars += [f"{key}={value!r}" for f in dataclasses.fields(config) if f.metadata.get("flatten")
                for key, value in to_dict(getattr(config, f.name)).items()]  # the env: env_id and env
    return " ".join(scalars)


def service_main(prog: str, doc: str, cls: type[C], run: Callable[[C, StopSignal], int], argv: list[str] | None) -> int:
    """The ``main`` of a service: its options, its config checked once, logging, then ``run``."""
    parser = argparse.ArgumentParser(prog=prog, description=doc.split("\n\n")[0])
    add_service_arguments(parser)
    args = parser.parse_args(argv)
    configure_logging(args.verbose)
    try:
        config = load_service_config(cls, args)
    except ConfigError as error:
        print(f"{prog}: {error}", file=sys.stderr)
        return EXIT_CONFIG
    logging.getLogger(prog.replace(" ", ".")).info("%s", settings_line(config))
    return run(config, StopSignal(args.exit_with_parent))
