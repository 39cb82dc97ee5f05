"""Wire throughput and latency between two processes over zenoh on 127.0.0.1 (shared memory off, as
between containers or machines).

    python benchmarks/bench_wire.py                 # 200 segments of 128 steps, 30 weight broadcasts
    python benchmarks/bench_wire.py --segments 50 --broadcasts 10

1. Rollout transport: segments with a sparse 15x192x192 uint8 BEV per step (zstd-1 compressed
   by the codec), published BLOCK by this process to a second process, which reports env steps per
   second received. The actor's encode and the learner's decode (decompression) are timed apart.
   Target (issue 6): more than 10x what the actors produce (a PlanRL actor makes tens to hundreds of
   env steps per second; Roach on a GPU box ~300).
2. Weight broadcast: the Roach policy's state_dict (1.5M parameters) encoded, published DROP, decoded and
   loaded into a policy by the second process, which acknowledges; round trip median and p99.
   Measured in ../shared/notes/zenoh_torch.md §4: ~18 ms for flat fp32 + msgpack.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from common.wire import keys
from common.ppo.segment import Segment
from common.wire.codec import decode_rollout, encode
from common.wire.rollout import RolloutBounds
from common.wire.session import WireConfig, declare_publisher, free_tcp_endpoint, open_session

REPO = Path(__file__).resolve().parents[1]
RUN = "bench"

RECEIVER = r"""
import sys, threading, time
import gymnasium as gym, numpy as np, torch
from common.policy import Policy, PolicyConfig
from common.wire import keys
from common.wire.session import WireConfig, declare_publisher, open_session
from common.wire.tensors import policy_from_bytes, state_dict_from_weights
torch.set_num_threads(1)
space = gym.spaces.Dict(bev=gym.spaces.Box(0, 255, (15, 192, 192), np.uint8),
                        measurements=gym.spaces.Box(-np.inf, np.inf, (6,), np.float32))
policy = Policy.build(PolicyConfig(), space, gym.spaces.Box(-1.0, 1.0, (2,), np.float32))
expected = int(sys.argv[2])
state = {"steps": 0, "segments": 0, "first": None, "last": None}
done = threading.Event()
with open_session(WireConfig(run="bench", listen=(sys.argv[1],))) as session:
    ack = declare_publisher(session, "planrl/bench/ack", "announcement")
    def on_rollout(sample):
        # The learner keeps payloads as they come and decodes at batch time: time the arrival here.
        payload = sample.payload.to_bytes()
        now = time.perf_counter()
        state["first"] = state["first"] or now
        state["last"] = now
        state["steps"] += int(sys.argv[3])
        state["segments"] += 1
        if state["segments"] == expected:
            done.set()
    def on_weights(sample):
        weights = policy_from_bytes(sample.payload.to_bytes())
        policy.load_state_dict(state_dict_from_weights(weights))
        ack.put(str(weights.version).encode())
    subs = [session.declare_subscriber(keys.rollouts("bench"), on_rollout),
            session.declare_subscriber(keys.weights("bench"), on_weights)]
    token = session.liveliness().declare_token(keys.alive("bench", "learner", "receiver"))
    done.wait(600)
    span = state["last"] - state["first"]
    print(f"RESULT {state['segments']} {state['steps']} {span}", flush=True)
    for line in sys.stdin:  # weight round trips go on until the parent closes stdin
        pass
"""


def sparse_bev_segment(steps: int, sequence: int, rng: np.random.Generator) -> Segment:
    """A segment whose BEV frames look like the raster's: a road band, route line, a few boxes."""
    bev = np.zeros((steps, 15, 192, 192), np.uint8)
    bev[:, 0, :, 70:122] = 255
    bev[:, 1, :, 95:97] = 255
    bev[:, 2, :, 70] = bev[:, 2, :, 121] = 255
    for t in range(steps):
        for channel in range(3, 7):
            row, column = rng.integers(20, 170, 2)
            bev[t, channel, row : row + 20, column : column + 9] = 255
        bev[t, 11, 10:14, 90:102] = 170
    return Segment(
        observations={"bev": bev, "measurements": rng.normal(size=(steps, 6)).astype(np.float32)},
        unit_actions=rng.uniform(0.05, 0.95, (steps, 2)).astype(np.float32),
        log_probs=rng.normal(size=steps).astype(np.float32),
        values=rng.normal(size=steps).astype(np.float32),
        rewards=rng.normal(size=steps).astype(np.float32),
        terminated=np.zeros(steps, bool), truncated=np.zeros(steps, bool), events=np.zeros(steps, np.int8),
        truncation_values=np.zeros(steps, np.float32), bootstrap_value=0.0, policy_version=0,
        actor_id="bench", env_index=0, sequence=sequence,
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--segments", type=int, default=200, help="segments sent (default 200)")
    parser.add_argument("--steps", type=int, default=128, help="env steps per segment (default 128)")
    parser.add_argument("--broadcasts", type=int, default=30, help="weight round trips timed (default 30)")
    args = parser.parse_args(argv)
    import gymnasium as gym

    from common.policy import Policy, PolicyConfig
    from common.wire.tensors import policy_to_bytes

    rng = np.random.default_rng(0)
    segments = [sparse_bev_segment(args.steps, i, rng) for i in range(8)]
    encode_ms = []
    for segment in segments * 3:
        started = time.perf_counter()
        payload = encode(segment)  # what the actor does, as does the decode below for the learner
        encode_ms.append(1000 * (time.perf_counter() - started))
    payloads = [encode(s) for s in segments]
    # What the learner's intake checks: its spaces, the segment length, the bounds of the numbers.
    bounds = RolloutBounds({"bev": ((15, 192, 192), "uint8"), "measurements": ((6,), "float32")}, 2, args.steps,
                           1000.0, 1e6, 1e6, 1e9)
    decode_ms = []
    for payload in payloads * 3:
        started = time.perf_counter()
        decode_rollout(payload, bounds)
        decode_ms.append(1000 * (time.perf_counter() - started))
    raw = segments[0].observations["bev"].nbytes / args.steps
    print(f"segment of {args.steps} steps: {len(payloads[0]) / args.steps:.0f} B/step on the wire "
          f"({raw:.0f} B/step raw BEV); encode median {np.median(encode_ms):.1f} ms "
          f"= {1000 * args.steps / np.median(encode_ms):,.0f} env steps/s of one actor core; decode median "
          f"{np.median(decode_ms):.1f} ms = {1000 * args.steps / np.median(decode_ms):,.0f} env steps/s of the learner")

    endpoint = free_tcp_endpoint()
    receiver = subprocess.Popen([sys.executable, "-c", RECEIVER, endpoint, str(args.segments), str(args.steps)], cwd=REPO,
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        with open_session(WireConfig(run=RUN, connect=(endpoint,))) as session:
            deadline = time.monotonic() + 60
            while not any(r.ok for r in session.liveliness().get(keys.alive(RUN, "learner", "receiver"), timeout=1)):
                if time.monotonic() > deadline:
                    raise SystemExit("receiver did not come up")
            rollouts = declare_publisher(session, keys.rollout(RUN, "bench"), "experience")
            started = time.perf_counter()
            for index in range(args.segments):
                rollouts.put(payloads[index % len(payloads)])
            publish_seconds = time.perf_counter() - started
            line = receiver.stdout.readline()
            _, count, steps, span = line.split()
            print(f"rollout transport: {count} segments, {steps} env steps; publish {publish_seconds:.2f} s; "
                  f"received at {int(steps) / max(float(span), 1e-9):,.0f} env steps/s")

            space = gym.spaces.Dict(bev=gym.spaces.Box(0, 255, (15, 192, 192), np.uint8),
                                    measurements=gym.spaces.Box(-np.inf, np.inf, (6,), np.float32))
            policy = Policy.build(PolicyConfig(), space, gym.spaces.Box(-1.0, 1.0, (2,), np.float32))
            acks = session.declare_subscriber("planrl/bench/ack")
            publisher = declare_publisher(session, keys.weights(RUN), "weights")
            round_trips = []
            for version in range(args.broadcasts + 3):
                started = time.perf_counter()
                publisher.put(policy_to_bytes(policy.state_dict(), policy.config, version))
                while acks.recv().payload.to_bytes() != str(version).encode():
                    pass
                if version >= 3:  # warm-up
                    round_trips.append(1000 * (time.perf_counter() - started))
            size = sum(p.numel() for p in policy.parameters())
            print(f"weight broadcast ({size:,} parameters): encode + publish + decode + load_state_dict + ack "
                  f"median {np.median(round_trips):.1f} ms, p99 {np.percentile(round_trips, 99):.1f} ms "
                  f"(notes §4: ~18 ms flat fp32)")
    finally:
        receiver.stdin.close()
        receiver.wait(30)
    return 0


if __name__ == "__main__":
    sys.exit(main())
