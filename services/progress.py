"""The progress display of ``planrl up``: one tqdm bar over the learner's env steps, fed by heartbeats.

A zenoh network may be shared, so a heartbeat is shown only when it is sane: its key names the service
and instance it claims, a service of that name holds its liveliness token, its clock is near ours, and
its figures are within bounds (env steps within the budget, at most one version per env step, no more
actors than hold actor tokens). Anything else is counted in ``rejected`` and never drawn. This keeps
stray or careless publishers off the bar; against a deliberate one, turn authentication and ACLs on
(deploy/README.md). After a resume, the rate and ETA count from the step the run resumed at.
"""

from __future__ import annotations

import sys
import threading
import time
from typing import Any

from common.wire.codec import decode
from common.wire.schema import Heartbeat, WireError

CLOCK_SKEW_S = 120.0
"""Heartbeats stamped further than this from our clock are refused [s]."""
LEARNER = "learner/learner"
EVALUATOR = "evaluator/evaluator"


def evaluator_doing(status: dict[str, Any]) -> str:
    """What the evaluator's heartbeat says it does: "idle", or the step it scores and its routes done."""
    if int(status.get("idle", 0)) == 1 or "scoring_step" not in status:
        return "idle"
    done, total = status.get("routes_done"), status.get("routes_total")
    routes = f" {done}/{total} routes" if done is not None and total else ""
    acting = f" {status['acting']}" if status.get("acting") else ""
    return f"scoring step {status['scoring_step']}{acting}{routes}"


def rate_and_eta(steps: float, seconds: float, remaining: float) -> str:
    """"812 steps/s, 1:23:45 left" for ``steps`` env steps in ``seconds`` with ``remaining`` to go."""
    from tqdm import tqdm

    if seconds <= 0 or steps <= 0:
        return "? steps/s"
    rate = steps / seconds
    return f"{rate:.0f} steps/s, {tqdm.format_interval(max(0.0, remaining) / rate)} left"


class Progress:
    """Latest sane heartbeat per service instance; a tqdm bar on a terminal, else a line per new version
    (and every 30 s)."""

    def __init__(self, total_steps: int, stream: Any = None) -> None:
        """``stream``: where the bar goes (default: stderr, drawn only on a terminal)."""
        from tqdm import tqdm

        self.total_steps = total_steps
        self.latest: dict[str, Heartbeat] = {}
        self.alive: set[str] = set()
        self.rejected = 0
        self._lock = threading.Lock()
        self.interactive = stream is not None or sys.stderr.isatty()
        self.bar = tqdm(total=total_steps, unit="step", dynamic_ncols=True, smoothing=0.1, file=stream or sys.stderr,
                        disable=not self.interactive)
        self._shown_version, self._shown_at = -1, time.monotonic()
        self._baseline_set = False
        self._base_step, self._base_time = 0, time.monotonic()
        self._joined: set[str] = set()
        self._heard: dict[str, float] = {}
        """instance -> when its latest sane heartbeat arrived (time.monotonic; kept when its token goes)."""
        self.silent: dict[str, float] = {}
        """Service name -> seconds without a heartbeat, for those quiet a while (planrl up sets it)."""

    def on_alive(self, sample: Any) -> None:
        """A liveliness change on planrl/<run>/alive/<service>/<instance>."""
        name = "/".join(str(sample.key_expr).split("/")[-2:])
        with self._lock:
            if str(sample.kind).endswith("PUT"):
                self.alive.add(name)
                self._joined.add(name)
            else:
                self.alive.discard(name)
                self.latest.pop(name, None)

    def on_sample(self, sample: Any) -> None:
        """A heartbeat on planrl/<run>/heartbeat/<service>/<instance>."""
        try:
            beat = decode(sample.payload.to_bytes(), Heartbeat)
        except WireError:
            beat = None
        name = "/".join(str(sample.key_expr).split("/")[-2:])
        with self._lock:
            if beat is None or not self._sane(name, beat):
                self.rejected += 1
                return
            self.latest[name] = beat
            self._heard[name] = time.monotonic()

    def last_heard(self, instance: str) -> float | None:
        """When the latest sane heartbeat of ``instance`` ("learner/learner") arrived (time.monotonic)."""
        with self._lock:
            return self._heard.get(instance)

    def has_joined(self, instance: str) -> bool:
        """Whether ``instance`` has held its liveliness token at any time."""
        with self._lock:
            return instance in self._joined

    def _sane(self, name: str, beat: Heartbeat) -> bool:
        if name != f"{beat.service}/{beat.instance}" or name not in self.alive:
            return False
        if abs(beat.time - time.time()) > CLOCK_SKEW_S:
            return False
        if beat.service != "learner":
            return True
        status = beat.status
        try:
            version, steps = int(status.get("version", 0)), int(status.get("env_steps", 0))
            pending, actors = int(status.get("pending_steps", 0)), int(status.get("actors", 0))
        except (TypeError, ValueError):
            return False
        alive_actors = sum(1 for other in self.alive if other.startswith("actor/"))
        return (0 <= steps <= 2 * self.total_steps and 0 <= version <= max(steps, 1) and 0 <= actors <= alive_actors
                and 0 <= pending <= 2 * self.total_steps)

    def waiting_actors(self) -> int:
        with self._lock:
            return sum(1 for name, beat in self.latest.items()
                       if name.startswith("actor/") and int(beat.status.get("waiting_for_weights", 0)) == 1)

    def render(self) -> None:
        with self._lock:
            learner, evaluator = self.latest.get(LEARNER), self.latest.get(EVALUATOR)
        if learner is None:
            return
        status = learner.status
        # Steps the learner holds for its next update count too: with thousands of steps per update, the
        # trained count alone would stand still for minutes.
        steps = int(status.get("env_steps", 0)) + int(status.get("pending_steps", 0))
        if not self._baseline_set:
            # A resumed run starts at its checkpoint's step: rate and ETA count from there, not from 0.
            self._baseline_set = True
            self.bar.reset(total=self.total_steps)
            self.bar.initial = self.bar.n = self.bar.last_print_n = int(status.get("env_steps", 0))
            self._base_step, self._base_time = self.bar.n, time.monotonic()
        self.bar.n = steps
        postfix = {"v": status.get("version"), "learner": status.get("phase"), "actors": status.get("actors"),
                   "ret": f"{float(status.get('episode_return', 0.0)):.2f}",
                   "r/step": f"{float(status.get('reward_per_step', 0.0)):.3f}", "stale": status.get("stale_segments")}
        waiting = self.waiting_actors()
        if waiting:
            postfix["waiting for weights"] = waiting
        if self.silent:
            postfix["silent"] = ",".join(f"{name} {seconds:.0f}s" for name, seconds in sorted(self.silent.items()))
        if evaluator is not None:
            postfix["eval"] = evaluator_doing(evaluator.status)
            if int(evaluator.status.get("best_step", -1)) >= 0:
                postfix["best"] = f"{float(evaluator.status['best_score']):.2f}@{evaluator.status['best_step']}"
        if self.interactive:
            self.bar.set_postfix(postfix, refresh=False)
            self.bar.refresh()
        elif status.get("version") != self._shown_version or time.monotonic() - self._shown_at > 30:
            self._shown_version, self._shown_at = status.get("version"), time.monotonic()
            fields = "  ".join(f"{key} {value}" for key, value in postfix.items())
            pace = rate_and_eta(steps - self._base_step, time.monotonic() - self._base_time, self.total_steps - steps)
            print(f"env steps {self.bar.n}/{self.bar.total}  {pace}  {fields}", file=sys.stderr, flush=True)

    def evaluator_idle_since(self, moment: float) -> bool:
        with self._lock:
            beat = self.latest.get(EVALUATOR)
        return beat is not None and beat.time > moment and int(beat.status.get("idle", 0)) == 1

    def say(self, message: str) -> None:
        """A line on the terminal that does not tear the bar."""
        if self.interactive:
            self.bar.write(message, file=self.bar.fp)
        else:
            print(message, file=sys.stderr, flush=True)

    def close(self) -> None:
        self.bar.close()
