"""A learner's inbox: rollout payloads from any actors, turned into the segments of the next PPO batch.

Used by the learner service and by ``planrl serial``.

Payloads are kept as they arrived (compressed: ~2-5 KB per step with a BEV instead of ~550 KB) and
decoded only when a batch is assembled, so the zenoh callback stays cheap and experience that arrives
during a long update costs little memory; the callback never blocks, so BLOCK publishers on the actors
never stall on a learner that is busy updating. At assembly, each segment is

- rejected (counted per actor) when it does not decode or does not fit the observation and action spaces;
- dropped as stale (counted) when its policy version lags the learner's by more than ``max_policy_lag``,
  or is ahead of it (weights of a learner incarnation that crashed before checkpointing);
- otherwise kept, until the kept segments hold ``samples_per_update`` env steps;
- dropped as surplus (counted), oldest first, beyond what the next update needs: payloads are decoded
  newest first and only until the update is covered, so a learner slower than its actors holds about one
  batch of decoded segments, not everything that arrived during its last update.

Before any of that, at arrival, the network is not trusted (anyone on a shared zenoh network can publish
under any actor id): a source that sends more bytes than its rate allows (a token bucket per source) has
the excess dropped, and the payloads held undecoded are capped in bytes, oldest dropped first. Both are
counted (``dropped``), so a flood costs bounded memory and shows on the learner's heartbeat.
"""

from __future__ import annotations

import collections
import dataclasses
import threading
import time
from collections.abc import Mapping

import gymnasium as gym
import numpy as np

from common.policy import FLAT_OBSERVATION_KEY
from common.ppo.segment import Segment
from common.wire.codec import Rejections, decode
from common.wire.schema import Rollout, WireError, check_spec


MIB = 1024 * 1024


def observation_spec(space: gym.Space) -> dict[str, tuple[tuple[int, ...], str]]:
    """{segment observation key: (per-step shape, dtype)} of the env's observation space: what an
    intake checks each decoded rollout against."""
    if isinstance(space, gym.spaces.Dict):
        return {name: (tuple(sub.shape), np.dtype(sub.dtype).name) for name, sub in space.spaces.items()}
    return {FLAT_OBSERVATION_KEY: (tuple(space.shape), np.dtype(space.dtype).name)}


@dataclasses.dataclass(frozen=True)
class IntakeLimits:
    max_pending_bytes: int = 1024 * MIB
    """Undecoded payloads held at most [bytes] (a real actor sends ~2-5 KB per env step)."""
    max_pending_payloads: int = 100_000
    source_bytes_per_s: float = 64 * MIB
    """Sustained rate allowed per source [bytes/s] (8 Town envs send ~2 MB/s)."""
    source_burst_bytes: int = 256 * MIB
    """Burst allowed per source above the rate [bytes]."""
    max_sources: int = 10_000
    """Sources whose rate is tracked; the longest quiet ones are forgotten first."""


class SegmentIntake:
    """Thread-safe: ``offer`` from zenoh's callback thread, ``take`` from the learner loop."""

    def __init__(
        self,
        observation_spec: Mapping[str, tuple[tuple[int, ...], str]],
        action_dim: int,
        max_policy_lag: int,
        limits: IntakeLimits = IntakeLimits(),
    ) -> None:
        self.observation_spec = dict(observation_spec)
        self.action_dim = action_dim
        self.max_policy_lag = max_policy_lag
        self.limits = limits
        self._payloads: collections.deque[tuple[str, bytes]] = collections.deque()
        self._pending_bytes = 0
        self._buckets: collections.OrderedDict[str, tuple[float, float]] = collections.OrderedDict()
        """source -> (bytes it may still send now, when that was computed)."""
        self.dropped: collections.Counter[str] = collections.Counter()
        """Payloads dropped at arrival: "rate" (a source over its rate), "full" (the byte or count cap)."""
        self.dropped_bytes = 0
        self._arrived = threading.Condition()
        self._kept: list[Segment] = []
        self.rejections = Rejections()
        self.received = 0
        self.stale_segments = 0
        self.stale_steps = 0
        self.surplus_segments = 0
        """Fresh segments dropped, oldest first, because more arrived than the next update uses."""
        self.accepted_steps = 0
        self.steps_by_actor: collections.Counter[str] = collections.Counter()
        """Fresh env steps received per actor (the actor id of the rollout key)."""

    def offer(self, source: str, payload: bytes) -> None:
        size, limits = len(payload), self.limits
        with self._arrived:
            self.received += 1
            now = time.monotonic()
            allowance, then = self._buckets.pop(source, (float(limits.source_burst_bytes), now))
            allowance = min(float(limits.source_burst_bytes), allowance + (now - then) * limits.source_bytes_per_s)
            if size > allowance or size > limits.max_pending_bytes:
                self._buckets[source] = (allowance, now)
                self._drop("rate" if size <= limits.max_pending_bytes else "full", size)
                return
            self._buckets[source] = (allowance - size, now)
            while len(self._buckets) > limits.max_sources:
                self._buckets.popitem(last=False)
            while self._payloads and (self._pending_bytes + size > limits.max_pending_bytes
                                      or len(self._payloads) >= limits.max_pending_payloads):
                _, oldest = self._payloads.popleft()
                self._pending_bytes -= len(oldest)
                self._drop("full", len(oldest))
            self._payloads.append((source, payload))
            self._pending_bytes += size
            self._arrived.notify()

    def _drop(self, reason: str, size: int) -> None:
        self.dropped[reason] += 1
        self.dropped_bytes += size

    def take(self, policy_version: int, samples: int, timeout: float) -> list[Segment] | None:
        """Segments holding at least ``samples`` fresh env steps, or None when ``timeout`` [s] passed first."""
        with self._arrived:
            if not self._payloads:
                self._arrived.wait(timeout)
            arrived = list(self._payloads)
            self._payloads.clear()
            self._pending_bytes = 0
        # Already kept segments may have gone stale when the version moved on since they arrived.
        fresh = [s for s in self._kept if self._is_fresh(s.policy_version, policy_version)]
        for segment in self._kept:
            if not self._is_fresh(segment.policy_version, policy_version):
                self.stale_segments += 1
                self.stale_steps += segment.length
        # Newest first, and only as many as the next update needs: actors that outrun the learner send
        # far more during one update than it can use, and a decoded step weighs 0.55 MB (the BEV).
        arrivals: list[Segment] = []
        needed = samples
        for index in range(len(arrived) - 1, -1, -1):
            if needed <= 0:
                self.surplus_segments += index + 1
                break
            source, payload = arrived[index]
            segment = self._keep(source, payload, policy_version)
            if segment is not None:
                arrivals.append(segment)
                needed -= segment.length
        self._kept = fresh + arrivals[::-1]
        while self._kept and sum(s.length for s in self._kept) - self._kept[0].length >= samples:
            self._kept.pop(0)
            self.surplus_segments += 1
        if sum(s.length for s in self._kept) < samples:
            return None
        batch, total = [], 0
        while self._kept and total < samples:
            segment = self._kept.pop(0)
            batch.append(segment)
            total += segment.length
        self.accepted_steps += total
        return batch

    @property
    def pending_steps(self) -> int:
        return sum(s.length for s in self._kept)

    def _is_fresh(self, segment_version: int, policy_version: int) -> bool:
        return 0 <= policy_version - segment_version <= self.max_policy_lag

    def _keep(self, source: str, payload: bytes, policy_version: int) -> Segment | None:
        """The payload's segment if it is valid and fresh; otherwise None, with the reason counted."""
        try:
            rollout = decode(payload, Rollout)
            check_spec(rollout, self.observation_spec, self.action_dim)
            segment = Segment(**rollout.to_dict())
        except (WireError, ValueError) as error:
            self.rejections.record(source, error)
            return None
        if not self._is_fresh(segment.policy_version, policy_version):
            self.stale_segments += 1
            self.stale_steps += segment.length
            return None
        self.steps_by_actor[source] += segment.length
        return segment
