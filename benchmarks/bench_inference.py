"""Batch-1 policy inference latency (Policy.act: Roach network, Beta sample, rescaling), next to the paper.

    python -m benchmarks.bench_inference [--calls 200] [--threads 1] [--device cpu]

Prints the median and p99 of N timed calls after a warm-up, for fp32 and for the default fast CPU
setting (channels_last + bf16 convolutions). Paper (RTX 3090 machine): RL inference 4.939 ms per step.
Issue target on the CPU: under 3 ms. Figures on a shared machine are noisy.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch

from common.policy import Policy, PolicyConfig

PAPER_INFERENCE_MS = 4.939
OBSERVATIONS = gym.spaces.Dict(
    bev=gym.spaces.Box(0, 255, (15, 192, 192), np.uint8),
    measurements=gym.spaces.Box(-np.inf, np.inf, (6,), np.float32),
)
ACTIONS = gym.spaces.Box(np.array([-3.2, -3.5], np.float32), np.array([3.5, 3.5], np.float32))
SETTINGS = (("fp32 eager", False, "off"), ("channels_last + bf16 convs", True, "on"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--calls", type=int, default=200)
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    observation = {
        "bev": ((rng.random((1, 15, 192, 192)) < 0.05) * 255).astype(np.uint8),
        "measurements": rng.normal(size=(1, 6)).astype(np.float32),
    }
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, device {args.device}, batch 1")
    policies = []
    for _, channels_last, bf16 in SETTINGS:
        torch.manual_seed(0)
        config = PolicyConfig(channels_last=channels_last, bf16_convolutions=bf16)
        policies.append(Policy.build(config, OBSERVATIONS, ACTIONS).to(args.device).eval())
    for policy in policies:
        for _ in range(20):
            policy.act(observation)
    # Settings take turns call by call, so a busy neighbour slows them all alike.
    times: list[list[float]] = [[] for _ in SETTINGS]
    for _ in range(args.calls):
        for index, policy in enumerate(policies):
            started = time.perf_counter()
            policy.act(observation)  # returns numpy, so a GPU run is synchronised by the copy back
            times[index].append((time.perf_counter() - started) * 1e3)
    print(f"{'setting':<32} {'median ms':>10} {'p99 ms':>8}   paper {PAPER_INFERENCE_MS} ms")
    for (name, _, _), setting_times in zip(SETTINGS, times):
        print(f"{name:<32} {np.median(setting_times):>10.2f} {np.percentile(setting_times, 99):>8.2f}")


if __name__ == "__main__":
    main()
