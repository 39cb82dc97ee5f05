"""A lost weights broadcast does not stall a paused actor: it asks the learner's queryable again.

The broadcast reaches each actor through a one-slot buffer, so anything published on the weights key
just after a version (here: junk, every few milliseconds) takes that version's place. Before the actor
re-queried, it then sat out its whole version_wait_s with no new weights.
"""

from __future__ import annotations

import threading
import time

from common.wire import keys
from tests.services.conftest import TINY_PPO, TOY_ENV, Watcher, wait_until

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
