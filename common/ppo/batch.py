"""From rollout segments to a PPO batch: GAE, exploration-prior tags, and minibatches.

``batch_from_segments`` groups segments per env (actor_id, env_index), orders them by sequence and
- runs GAE on each segment (its ``bootstrap_value`` continues the episode past the segment's end);
- tags the last N_z steps before every event-ended episode end with that event's prior (paper §III-B).
  Tags run back across consecutive segments of one env (sequence numbers without a gap) and stop at the
  previous episode end, so a short episode is tagged only over its own steps.
"""

from __future__ import annotations

import collections
from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING, NamedTuple

import cv2
import numpy as np
import torch

from common.ppo.gae import gae
from common.ppo.segment import EVENTS, Segment, event_code

if TYPE_CHECKING:
    from common.ppo.update import PpoConfig


class RolloutBatch(NamedTuple):
    """B samples for PPO, as CPU (or device) tensors; a minibatch is a RolloutBatch too."""

    observations: dict[str, torch.Tensor]
    """Observation tensors (B, ...) by key."""
    unit_actions: torch.Tensor
    """(B, A) behaviour unit actions in (0, 1)."""
    log_probs: torch.Tensor
    """(B,) behaviour log-probs."""
    values: torch.Tensor
    """(B,) behaviour value estimates."""
    advantages: torch.Tensor
    """(B,) GAE advantages (raw; the Learner normalises them)."""
    returns: torch.Tensor
    """(B,) value targets (advantages + values)."""
    prior_alpha: torch.Tensor
    """(B, A) α of the exploration prior where tagged (1 elsewhere)."""
    prior_beta: torch.Tensor
    """(B, A) β of the exploration prior where tagged (1 elsewhere)."""
    prior_mask: torch.Tensor
    """(B, A) bool: this step and action dimension carry an exploration prior."""


def prior_table(
    priors: Sequence[tuple[str, int, float, float]], action_size: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(α, β, mask), each (len(EVENTS) + 1, A), indexed by event code (row 0: no event, no prior)."""
    alpha = np.ones((len(EVENTS) + 1, action_size), np.float32)
    beta = np.ones_like(alpha)
    mask = np.zeros_like(alpha, dtype=bool)
    for event, dimension, prior_alpha, prior_beta in priors:
        if dimension >= action_size:
            raise ValueError(f"exploration prior for {event} targets dimension {dimension}, actions have {action_size}")
        code = event_code(event)
        alpha[code, dimension], beta[code, dimension], mask[code, dimension] = prior_alpha, prior_beta, True
    return alpha, beta, mask


def exploration_tags(events: np.ndarray, episode_ends: np.ndarray, steps: int) -> np.ndarray:
    """(T,) event code per step: the code of the event that ends the step's episode within ``steps``
    steps (counting the ending step itself), else 0. Inputs are one env's consecutive steps."""
    tags = np.zeros(len(events), np.int8)
    current, remaining = 0, 0
    for t in range(len(events) - 1, -1, -1):
        if episode_ends[t] or events[t]:
            current, remaining = int(events[t]), (steps if events[t] else 0)
        if remaining > 0:
            tags[t] = current
            remaining -= 1
    return tags


def _chains(segments: Sequence[Segment]) -> list[list[Segment]]:
    """Runs of consecutive segments (no sequence gap) of each env, in order."""
    by_env: dict[tuple[str, int], list[Segment]] = collections.defaultdict(list)
    for segment in segments:
        by_env[(segment.actor_id, segment.env_index)].append(segment)
    chains = []
    for env_segments in by_env.values():
        env_segments.sort(key=lambda s: s.sequence)
        chain = [env_segments[0]]
        for segment in env_segments[1:]:
            if segment.sequence == chain[-1].sequence:
                raise ValueError(
                    f"two segments of actor {segment.actor_id!r} env {segment.env_index} share sequence {segment.sequence}"
                )
            if segment.sequence == chain[-1].sequence + 1:
                chain.append(segment)
            else:
                chains.append(chain)
                chain = [segment]
        chains.append(chain)
    return chains


def batch_from_segments(segments: Sequence[Segment], config: PpoConfig,
                        pictures: dict[str, np.ndarray] | None = None) -> RolloutBatch:
    """One PPO batch from any number of segments (of any lengths); see the module docstring.

    ``pictures``, a dict the caller keeps from one call to the next, holds the stacked images: the batch's
    image tensors are then views of it, valid until the next call with the same dict. A learner, done with
    each batch before it builds the next, so stops allocating one afresh per update: the compact preset's
    283 MB cost 0.4-3 s of page faults each time on a 2-core machine, against 0.08 s to fill a reused one.
    """
    if not segments:
        raise ValueError("batch_from_segments needs at least one segment")
    keys = set(segments[0].observations)
    if any(set(s.observations) != keys for s in segments):
        raise ValueError("all segments must carry the same observation keys")
    action_size = segments[0].unit_actions.shape[1]
    table_alpha, table_beta, table_mask = prior_table(config.exploration_priors, action_size)

    chains = _chains(segments)
    ordered = [segment for chain in chains for segment in chain]
    tags = np.concatenate(
        [
            exploration_tags(
                np.concatenate([s.events for s in chain]),
                np.concatenate([s.terminated | s.truncated for s in chain]),
                config.exploration_steps,
            )
            for chain in chains
        ]
    )
    advantages, returns = _advantages(ordered, config)

    def cat(name: str) -> torch.Tensor:
        return torch.from_numpy(np.concatenate([getattr(s, name) for s in ordered]))

    return RolloutBatch(
        observations={key: _stacked([s.observations[key] for s in ordered], key, pictures) for key in keys},
        unit_actions=cat("unit_actions").float(),
        log_probs=cat("log_probs").float(),
        values=cat("values").float(),
        advantages=torch.from_numpy(advantages),
        returns=torch.from_numpy(returns),
        prior_alpha=torch.from_numpy(table_alpha[tags]),
        prior_beta=torch.from_numpy(table_beta[tags]),
        prior_mask=torch.from_numpy(table_mask[tags]),
    )


def _stacked(arrays: Sequence[np.ndarray], key: str, pictures: dict[str, np.ndarray] | None) -> torch.Tensor:
    """The segments' rows in one tensor. Images (B, C, H, W) come out in channels_last memory (strides of
    B, H, W, C), the layout the CPU convolutions read: the layout change is made here, where every row is
    copied anyway, and not once per minibatch (where it was a third of the update's time). Each image is
    one 2-D transpose, (C, H·W) to (H·W, C), which OpenCV makes 2-3x faster for uint8 than numpy's strided copy."""
    if arrays[0].ndim != 4:
        return torch.from_numpy(np.concatenate(arrays))
    _, channels, height, width = arrays[0].shape
    rows, dtype = sum(len(a) for a in arrays), arrays[0].dtype
    stacked = None if pictures is None else pictures.get(key)
    if stacked is None or len(stacked) < rows or stacked.shape[1:] != (height, width, channels) or stacked.dtype != dtype:
        stacked = np.empty((rows, height, width, channels), dtype)
        if pictures is not None:
            pictures[key] = stacked
    stacked = stacked[:rows]
    flat = stacked.reshape(rows, height * width, channels)
    start = 0
    for array in arrays:
        if dtype == np.uint8:
            for image in array.reshape(len(array), channels, height * width):
                cv2.transpose(image, dst=flat[start])
                start += 1
        else:  # OpenCV takes no bool or int64 matrices; numpy copies any dtype
            np.copyto(stacked[start : start + len(array)], array.transpose(0, 2, 3, 1))
            start += len(array)
    return torch.from_numpy(stacked).permute(0, 3, 1, 2)


def _advantages(ordered: Sequence[Segment], config: PpoConfig) -> tuple[np.ndarray, np.ndarray]:
    """GAE for each segment, computed side by side for segments of equal length, returned in order."""
    advantages: list[np.ndarray | None] = [None] * len(ordered)
    returns: list[np.ndarray | None] = [None] * len(ordered)
    by_length: dict[int, list[int]] = collections.defaultdict(list)
    for index, segment in enumerate(ordered):
        by_length[segment.length].append(index)
    for indices in by_length.values():
        group = [ordered[i] for i in indices]

        def stack(name: str) -> np.ndarray:
            return np.stack([getattr(s, name) for s in group], axis=1)

        group_advantages, group_returns = gae(
            stack("rewards"),
            stack("values"),
            stack("terminated"),
            stack("truncated"),
            stack("truncation_values"),
            np.array([s.bootstrap_value for s in group]),
            config.gamma,
            config.gae_lambda,
        )
        for column, index in enumerate(indices):
            advantages[index] = group_advantages[:, column]
            returns[index] = group_returns[:, column]
    return np.concatenate(advantages), np.concatenate(returns)


def minibatches(batch: RolloutBatch, size: int, generator: torch.Generator | None = None) -> Iterator[RolloutBatch]:
    """Shuffled minibatches of ``size`` covering the batch once; the last holds the remainder.

    Each minibatch is a fresh copy; ``Minibatcher`` gives the same minibatches in reused buffers."""
    count = len(batch.log_probs)
    order = torch.randperm(count, generator=generator).to(batch.log_probs.device)
    for start in range(0, count, size):
        index = order[start : start + size]
        fields = {name: value[index] for name, value in batch._asdict().items() if name != "observations"}
        yield RolloutBatch(observations={k: v[index] for k, v in batch.observations.items()}, **fields)


class Minibatcher:
    """The minibatches of ``minibatches``, gathered into buffers that every step of every epoch and update reuses.

    A fresh minibatch of the compact preset's BEVs is 35 MB of uint8 (141 MB at 192 px); allocating it
    per step costs more in page faults than the gather itself (benchmarks/bench_ppo.py). So the batch is
    kept as it came, and each step copies its rows into the same buffers. A yielded minibatch is valid
    until the next one is drawn: use it, do not keep it.
    """

    def __init__(self, size: int) -> None:
        self.size = size
        self._buffers: dict[str, torch.Tensor] = {}

    def _buffer(self, name: str, source: torch.Tensor) -> torch.Tensor:
        """The buffer for ``name``, made anew only when the source's row shape, dtype or device changes."""
        rows = min(self.size, len(source))
        buffer = self._buffers.get(name)
        if (
            buffer is None
            or len(buffer) < rows
            or buffer.shape[1:] != source.shape[1:]
            or buffer.stride() != source[:rows].stride()
            or buffer.dtype != source.dtype
            or buffer.device != source.device
        ):
            buffer = torch.empty_like(source[:rows])  # same strides: a channels_last picture stays one
            self._buffers[name] = buffer
        return buffer

    def shuffled(self, batch: RolloutBatch, generator: torch.Generator | None = None) -> Iterator[RolloutBatch]:
        """One pass over ``batch`` in a fresh random order (the order ``minibatches`` draws)."""
        count = len(batch.log_probs)
        order = torch.randperm(count, generator=generator).to(batch.log_probs.device)
        sources = {name: value for name, value in batch._asdict().items() if name != "observations"}
        sources.update({f"observations/{key}": value for key, value in batch.observations.items()})
        buffers = {name: self._buffer(name, source) for name, source in sources.items()}
        for start in range(0, count, self.size):
            index = order[start : start + self.size]
            gathered = {
                name: torch.index_select(source, 0, index, out=buffers[name][: len(index)])
                for name, source in sources.items()
            }
            observations = {key: gathered.pop(f"observations/{key}") for key in batch.observations}
            yield RolloutBatch(observations=observations, **gathered)


def episode_statistics(segments: Sequence[Segment]) -> dict[str, float]:
    """Means of the episodes that ended in these segments, the mean reward per step, and event counts, for
    the training log. The reward per step compares across runs whose episodes are cut at other lengths."""
    returns = np.concatenate([s.episode_returns for s in segments]) if segments else np.zeros(0)
    lengths = np.concatenate([s.episode_lengths for s in segments]) if segments else np.zeros(0)
    stats: dict[str, float] = {"episodes": float(len(returns))}
    if segments:
        stats["reward_per_step"] = float(np.mean(np.concatenate([s.rewards for s in segments])))
    if len(returns):
        stats["episode_return"] = float(np.mean(returns))
        stats["episode_length"] = float(np.mean(lengths))
    for event in EVENTS:
        stats[f"events/{event}"] = float(sum(s.event_counts.get(event, 0) for s in segments))
    return stats
