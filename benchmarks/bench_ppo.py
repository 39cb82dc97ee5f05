"""PPO update throughput of each preset's network: samples/s through forward + backward + Adam, minibatch 256.

    python -m benchmarks.bench_ppo [--steps 6] [--threads 2] [--device cpu] [--schedule]

Each setting runs one-epoch updates over a 256-sample batch (one minibatch step: Beta log-prob and
entropy, clipped surrogate, exploration KL, value loss, backward, grad-norm clip, Adam) and prints the
median and p99 throughput, the speed-up over the first setting and the minutes one update of the
preset's own schedule takes (samples per update × epochs sample passes). Settings: the paper preset
(192 px BEV, Roach's CNN) and the compact one (96 px, compact CNN; common/presets.py), each in fp32
eager, channels_last fp32 (the default on a CPU without native bf16) and channels_last with bf16
autocast over the convolutions (the default on a CPU with it: AVX512-BF16 or AMX). On an AVX2-only CPU
bf16 is emulated: on 2026-12-25 (AMD EPYC, AVX2) compact cl + bf16 ran 156 samples/s against 553 for
fp32 eager. ``--schedule`` then times whole updates of the compact preset's own schedule (2048 samples × 2
epochs in minibatches of 256, from a batch laid out as ``batch_from_segments`` lays it out) with the
default for its device. Issue 18's target on 2 CPU cores: compact ≥ 1,500 samples/s. Figures on a shared machine are noisy:
compare settings within one run (they take turns step by step), and old code with new in one session.
Where other processes keep both cores busy, ``--threads 2`` can run 4x slower than ``--threads 1`` (each
op ends in a barrier that waits for the preempted thread): on 2026-12-20, load 3-7, compact cl + bf16 gave
76-326 samples/s with 2 threads and 990-1367 with 1.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import gymnasium as gym
import numpy as np
import torch

from common.policy import Policy
from common.policy.network import has_native_bf16
from common.ppo.batch import RolloutBatch
from common.ppo.update import Learner, PpoConfig, resolve_device
from common.presets import get_preset

ACTIONS = gym.spaces.Box(np.array([-3.2, -3.5], np.float32), np.array([3.5, 3.5], np.float32))


def observations(size: int) -> gym.spaces.Dict:
    return gym.spaces.Dict(bev=gym.spaces.Box(0, 255, (15, size, size), np.uint8),
                           measurements=gym.spaces.Box(-np.inf, np.inf, (6,), np.float32))


OBSERVATIONS = observations(192)


def synthetic_batch(size: int, bev_size: int = 192) -> RolloutBatch:
    generator = torch.Generator().manual_seed(0)
    mask = torch.zeros(size, 2, dtype=torch.bool)
    mask[: size // 4, 0] = True
    return RolloutBatch(
        observations={
            # channels_last, as batch_from_segments stores pictures
            "bev": ((torch.rand(size, 15, bev_size, bev_size, generator=generator) < 0.05).to(torch.uint8) * 255)
            .contiguous(memory_format=torch.channels_last),
            "measurements": torch.randn(size, 6, generator=generator),
        },
        unit_actions=torch.rand(size, 2, generator=generator) * 0.98 + 0.01,
        log_probs=torch.randn(size, generator=generator),
        values=torch.randn(size, generator=generator),
        advantages=torch.randn(size, generator=generator),
        returns=torch.randn(size, generator=generator),
        prior_alpha=torch.ones(size, 2),
        prior_beta=torch.full((size, 2), 2.5),
        prior_mask=mask,
    )


SETTINGS = (
    # (name, preset, channels_last, bf16 convolutions)
    ("paper 192 px fp32 eager", "paper", False, False),
    ("paper 192 px cl + fp32", "paper", True, False),
    ("paper 192 px cl + bf16", "paper", True, True),
    ("compact 96 px fp32 eager", "compact", False, False),
    ("compact 96 px cl + fp32", "compact", True, False),
    ("compact 96 px cl + bf16", "compact", True, True),
)


def build_policy(preset: str, channels_last: bool, bf16: bool | None) -> Policy:
    """None for bf16: "auto", settled by the learner for its device."""
    torch.manual_seed(0)
    chosen = get_preset(preset)
    setting = "auto" if bf16 is None else "on" if bf16 else "off"
    config = dataclasses.replace(chosen.policy, channels_last=channels_last, bf16_convolutions=setting)
    return Policy.build(config, observations(chosen.bev.size_px), ACTIONS)


def build_learner(preset: str, channels_last: bool, bf16: bool, minibatch: int, device: str) -> Learner:
    ppo = PpoConfig(samples_per_update=minibatch, minibatch_size=minibatch, epochs=1, target_kl=0.0)
    return Learner(build_policy(preset, channels_last, bf16), ppo, device)


def timed_step(learner: Learner, batch: RolloutBatch) -> float:
    """Samples/s of one minibatch step."""
    started = time.perf_counter()
    learner.update(batch)
    if learner.device.type == "cuda":
        torch.cuda.synchronize()
    return len(batch.log_probs) / (time.perf_counter() - started)


def time_schedule(device: str, updates: int) -> None:
    """Seconds per update of the compact preset's own schedule (the KL early stop off, so every epoch runs)."""
    schedule = dataclasses.replace(get_preset("compact").ppo, target_kl=0.0)
    learner = Learner(build_policy("compact", True, None), schedule, device)
    batch = synthetic_batch(schedule.samples_per_update, get_preset("compact").bev.size_px)
    learner.update(batch)  # warm-up
    seconds = []
    for _ in range(updates):
        started = time.perf_counter()
        learner.update(batch)
        seconds.append(time.perf_counter() - started)
    median = float(np.median(seconds))
    passes = schedule.samples_per_update * schedule.epochs
    precision = "bf16" if learner.policy.bev_encoder.bf16_convolutions else "fp32"
    print(f"compact schedule ({schedule.samples_per_update} samples x {schedule.epochs} epochs, minibatch "
          f"{schedule.minibatch_size}, cl + {precision}): {median:.2f} s per update (median of {updates}), "
          f"{passes / median:.0f} samples/s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=6, help="timed minibatch steps per setting")
    parser.add_argument("--minibatch", type=int, default=256)
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--device", default="cpu", help='"cpu", "cuda" or "auto"')
    parser.add_argument("--schedule", type=int, default=0, metavar="N",
                        help="also time N whole updates of the compact preset's schedule")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, device {args.device}, minibatch {args.minibatch}")
    batches = {preset: synthetic_batch(args.minibatch, get_preset(preset).bev.size_px) for preset in ("paper", "compact")}
    learners = [build_learner(preset, channels_last, bf16, args.minibatch, args.device)
                for _, preset, channels_last, bf16 in SETTINGS]
    for learner, (_, preset, _, _) in zip(learners, SETTINGS):  # warm-up: allocator, oneDNN primitive caches
        for _ in range(2):
            learner.update(batches[preset])
    # Settings take turns step by step, so a busy neighbour slows them all alike.
    rates: list[list[float]] = [[] for _ in SETTINGS]
    for _ in range(args.steps):
        for index, (learner, (_, preset, _, _)) in enumerate(zip(learners, SETTINGS)):
            rates[index].append(timed_step(learner, batches[preset]))
    print(f"{'setting':<26} {'median samples/s':>17} {'p99-slow':>9} {'vs first':>9} {'min/update of its preset':>25}")
    first = None
    for (name, preset, _, _), setting_rates in zip(SETTINGS, rates):
        median, slow = float(np.median(setting_rates)), float(np.percentile(setting_rates, 1))
        first = first or median
        schedule = get_preset(preset).ppo
        minutes = schedule.samples_per_update * schedule.epochs / median / 60
        print(f"{name:<26} {median:>17.0f} {slow:>9.0f} {median / first:>8.2f}x {minutes:>25.2f}")
    device = resolve_device(args.device)
    chosen = "cl + bf16" if has_native_bf16(device) else f"cl + fp32 (no native bf16 on this {device.type})"
    print(f"the policy's default here (bf16_convolutions = auto): {chosen}")
    print("issue 18 target on 2 CPU cores: compact >= 1500 samples/s with the default")
    if args.schedule:
        time_schedule(args.device, args.schedule)


if __name__ == "__main__":
    main()
