"""PPO update throughput of Roach's network: samples/s through forward + backward + Adam, minibatch 256.

    python -m benchmarks.bench_ppo [--steps 5] [--threads 2] [--device cpu]

Each setting runs one-epoch updates over a 256-sample batch (one minibatch step: Beta log-prob and
entropy, clipped surrogate, exploration KL, value loss, backward, grad-norm clip, Adam) and prints the
median and p99 throughput. Settings: fp32 eager; channels_last; channels_last + bf16 autocast over the
convolutions (the default on a CPU with native bf16). Issue target on 2 CPU cores: ≥ 300 samples/s.
Roach's schedule needs 12288 × 20 = 245,760 sample passes per update, printed as minutes per update.
Figures on a shared machine are noisy: compare settings within one run.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch

from common.policy import Policy, PolicyConfig
from common.ppo.batch import RolloutBatch
from common.ppo.update import Learner, PpoConfig

OBSERVATIONS = gym.spaces.Dict(
    bev=gym.spaces.Box(0, 255, (15, 192, 192), np.uint8),
    measurements=gym.spaces.Box(-np.inf, np.inf, (6,), np.float32),
)
ACTIONS = gym.spaces.Box(np.array([-3.2, -3.5], np.float32), np.array([3.5, 3.5], np.float32))
PAPER_SAMPLE_PASSES = 12288 * 20


def synthetic_batch(size: int) -> RolloutBatch:
    generator = torch.Generator().manual_seed(0)
    mask = torch.zeros(size, 2, dtype=torch.bool)
    mask[: size // 4, 0] = True
    return RolloutBatch(
        observations={
            "bev": (torch.rand(size, 15, 192, 192, generator=generator) < 0.05).to(torch.uint8) * 255,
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
    # (name, channels_last, bf16 convolutions)
    ("fp32 eager", False, False),
    ("channels_last", True, False),
    ("channels_last + bf16 convs", True, True),
)


def build_learner(channels_last: bool, bf16: bool, minibatch: int, device: str) -> Learner:
    torch.manual_seed(0)
    config = PolicyConfig(channels_last=channels_last, bf16_convolutions="on" if bf16 else "off")
    policy = Policy.build(config, OBSERVATIONS, ACTIONS)
    ppo = PpoConfig(samples_per_update=minibatch, minibatch_size=minibatch, epochs=1, target_kl=0.0)
    return Learner(policy, ppo, device)


def timed_step(learner: Learner, batch: RolloutBatch) -> float:
    """Samples/s of one minibatch step."""
    started = time.perf_counter()
    learner.update(batch)
    if learner.device.type == "cuda":
        torch.cuda.synchronize()
    return len(batch.log_probs) / (time.perf_counter() - started)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=6, help="timed minibatch steps per setting")
    parser.add_argument("--minibatch", type=int, default=256)
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--device", default="cpu", help='"cpu", "cuda" or "auto"')
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, device {args.device}, minibatch {args.minibatch}")
    batch = synthetic_batch(args.minibatch)
    learners = [build_learner(channels_last, bf16, args.minibatch, args.device) for _, channels_last, bf16 in SETTINGS]
    for learner in learners:  # warm-up: allocator, oneDNN primitive caches
        for _ in range(2):
            learner.update(batch)
    # Settings take turns step by step, so a busy neighbour slows them all alike.
    rates: list[list[float]] = [[] for _ in SETTINGS]
    for _ in range(args.steps):
        for index, learner in enumerate(learners):
            rates[index].append(timed_step(learner, batch))
    print(f"{'setting':<32} {'median samples/s':>17} {'p99-slow samples/s':>19} {'min/Roach update':>17}")
    for (name, _, _), setting_rates in zip(SETTINGS, rates):
        median, slow = float(np.median(setting_rates)), float(np.percentile(setting_rates, 1))
        print(f"{name:<32} {median:>17.0f} {slow:>19.0f} {PAPER_SAMPLE_PASSES / median / 60:>17.1f}")
    print("issue target on 2 CPU cores: >= 300 samples/s (notes: eager fp32 ~155, channels_last + bf16 ~307)")


if __name__ == "__main__":
    main()
