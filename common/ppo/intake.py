"""A learner's inbox: rollout payloads from any actors, turned into the segments of the next PPO batch.

Used by the learner service and by ``planrl serial``.

Payloads are kept as they arrived (compressed: ~2-5 KB per step with a BEV instead of ~550 KB) and
decoded only when a batch is assembled, so the zenoh callback stays cheap and experience that arrives
during a long update costs little memory; the callback never blocks, so BLOCK publishers on the actors
never stall on a learner that is busy updating. At assembly, each segment is

- rejected (counted per actor) when it does not decode, does not fit the observation and action spaces,
  is longer than the actors' segment length, or holds numbers no env or policy of the run produces
  (``IntakeLimits``' bounds on rewards, values, log-probs and episode returns);
- dropped as a duplicate (counted) when a segment of the same (actor, env, sequence) was taken before: a
  message sent twice must not enter a batch twice;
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
from common.wire.codec import Rejections, decode_rollout
from common.wire.rollout import RolloutBounds
from common.wire.schema import WireError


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
    max_segment_steps: int = 4096
    """Longest rollout accepted [env steps]: the actors' segment_length (the learner sets it). A longer one
    would count more env steps toward the budget than any actor collects at once."""
    max_abs_reward: float = 1000.0
    """Largest |reward| of one step accepted. PlanRL's reward lies within [-32, 2] per step (eqs. 1-6: the
    terminal penalty is -1 - speed [m/s]), the toy envs' within [-2, 2]; a user's env with larger rewards
    raises it (learner setting max_abs_reward)."""
    max_abs_value: float = 1e6
    """Largest |value estimate| accepted (values, truncation and bootstrap values): 1000 steps of the
    largest reward, a discounted return with gamma = 0.999 (anything a value head trained on bounded
    rewards reaches, with room)."""
    max_abs_log_prob: float = 1e6
    """Largest |log-prob| of a step accepted: the policy's Beta heads, with concentrations within
    [1e-3, 1e4] and unit actions within [1e-6, 1 - 1e-6], give at most about 1.4e5 per action dimension."""
    max_abs_episode_return: float = 1e9
    """Largest |episode return| accepted (the largest reward over a million-step episode)."""
    duplicates_remembered: int = 1_000_000
    """(actor, env, sequence) keys of taken segments remembered to drop duplicates (about 100 bytes each)."""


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
        self.bounds = RolloutBounds(self.observation_spec, action_dim, limits.max_segment_steps, limits.max_abs_reward,
                                    limits.max_abs_value, limits.max_abs_log_prob, limits.max_abs_episode_return)
        """What a rollout must fit, checked by the decoder as it reads it."""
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
        self.duplicate_segments = 0
        """Segments dropped because one of the same (actor, env, sequence) was taken already."""
        self._seen: collections.OrderedDict[tuple[str, int, int], None] = collections.OrderedDict()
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
        holding = {_identity(segment) for segment in fresh}
        for index in range(len(arrived) - 1, -1, -1):
            if needed <= 0:
                self.surplus_segments += index + 1
                break
            source, payload = arrived[index]
            segment = self._keep(source, payload, policy_version, holding)
            if segment is not None:
                holding.add(_identity(segment))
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
        for segment in batch:
            self._seen[_identity(segment)] = None
        while len(self._seen) > self.limits.duplicates_remembered:
            self._seen.popitem(last=False)
        return batch

    @property
    def pending_steps(self) -> int:
        return sum(s.length for s in self._kept)

    def _is_fresh(self, segment_version: int, policy_version: int) -> bool:
        return 0 <= policy_version - segment_version <= self.max_policy_lag

    def _keep(self, source: str, payload: bytes, policy_version: int,
              holding: set[tuple[str, int, int]]) -> Segment | None:
        """The payload's segment if it is valid, fresh and neither taken before nor among ``holding``;
        otherwise None, with the reason counted."""
        try:
            segment = decode_rollout(payload, self.bounds)
        except WireError as error:
            self.rejections.record(source, error)
            return None
        identity = _identity(segment)
        if identity in self._seen or identity in holding:
            self.duplicate_segments += 1
            return None
        if not self._is_fresh(segment.policy_version, policy_version):
            self.stale_segments += 1
            self.stale_steps += segment.length
            return None
        self.steps_by_actor[source] += segment.length
        return segment


def _identity(segment: Segment) -> tuple[str, int, int]:
    return segment.actor_id, segment.env_index, segment.sequence
