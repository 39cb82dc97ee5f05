"""A lost weights broadcast stalls nothing: a paused actor asks the learner's queryable again, and a
learner that receives stale segments sends its weights again.

The broadcast reaches each actor through a one-slot buffer, so anything published on the weights key
just after a version (here: junk, every few milliseconds) takes that version's place. Before the actor
re-queried, it then sat out its whole version_wait_s with no new weights.
"""

from __future__ import annotations

import threading
import time

from common.wire import keys
from common.wire.codec import decode, encode
from common.wire.schema import Weights
from common.wire.session import declare_publisher
from tests.services.conftest import TINY_PPO, TOY_ENV, Watcher, toy_segment, wait_until

RUN = "stall"


def sets(*pairs: str) -> list[str]:
    return [argument for pair in pairs for argument in ("--set", pair)]


def test_an_actor_that_missed_the_broadcast_fetches_the_weights(services, endpoint, tmp_path):
    wire = ["--run", RUN, "--mode", "client", "--connect", endpoint]
    services.start("router", ["router", "--listen", endpoint])
    services.start("learner", ["learner", *wire, *sets(f'env_id="{TOY_ENV}"', f'run_dir="{tmp_path}"', *TINY_PPO,
                                                      "torch_threads=1")])
    services.start("actor-0", ["actor", *wire, *sets('actor_id="actor-0"', f'env_id="{TOY_ENV}"', "in_process=true",
                                                    "segment_length=32", "num_envs=2", "steps_per_version=256",
                                                    "version_wait_s=60.0")])
    watcher = Watcher(RUN, endpoint)
    learner = lambda: watcher.status("learner/learner")  # noqa: E731
    done = threading.Event()

    def flood() -> None:
        publisher = watcher.session.declare_publisher(keys.weights(RUN))
        while not done.wait(0.003):
            publisher.put(b"\x00junk")
        publisher.undeclare()

    try:
        wait_until(lambda: learner().get("version", -1) >= 1, 60, "a first update", services.logs)
        flooder = threading.Thread(target=flood, daemon=True)
        flooder.start()
        started = time.monotonic()
        version = learner()["version"]
        # Each further version needs the actor to have taken the previous one; 60 s of waiting per lost
        # broadcast would take minutes.
        wait_until(lambda: learner().get("version", -1) >= version + 3, 30, "three updates under junk", services.logs)
        assert watcher.status("actor/actor-0").get("weights_rejected", 0) > 0
        print(f"three updates under a junk flood in {time.monotonic() - started:.1f} s")
    finally:
        done.set()
        watcher.close()


def test_stale_segments_bring_the_weights_again(services, endpoint, tmp_path):
    """An actor that never pauses for weights only hears broadcasts; after a lost one (weights go out
    DROP) it sends stale segments, and before the learner answered them with its weights, nothing moved
    again: no fresh segment, no update, no broadcast (the distributed test stalled so)."""
    wire = ["--run", RUN, "--mode", "client", "--connect", endpoint]
    services.start("router", ["router", "--listen", endpoint])
    services.start("learner", ["learner", *wire, *sets(f'env_id="{TOY_ENV}"', f'run_dir="{tmp_path}"', *TINY_PPO,
                                                      "torch_threads=1")])
    watcher = Watcher(RUN, endpoint)
    versions: list[int] = []
    subscriber = watcher.session.declare_subscriber(
        keys.weights(RUN), lambda sample: versions.append(decode(sample.payload.to_bytes(), Weights).version))
    try:
        wait_until(lambda: watcher.status("learner/learner").get("version") == 0, 60, "the learner up", services.logs)
        publisher = declare_publisher(watcher.session, keys.rollout(RUN, "behind"), "experience")
        # Made with the weights of a version the learner never had: stale, however far it is.
        stale = encode(toy_segment(policy_version=5, actor_id="behind"))
        wait_until(lambda: publisher.put(stale) or len(versions) >= 2, 20, "the weights sent again", services.logs)
        assert set(versions) == {0}
        wait_until(lambda: watcher.status("learner/learner").get("stale_segments", 0) > 0, 10, "stale counted")
    finally:
        subscriber.undeclare()
        watcher.close()
