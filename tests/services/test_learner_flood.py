"""A learner process flooded with big rollout payloads drops and counts them instead of holding them."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from common.wire import keys
from tests.services.conftest import TOY_ENV, Watcher, wait_until

RUN = "flood"
MIB = 1024 * 1024


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return 0.0


@pytest.mark.slow
def test_a_flood_from_one_source_is_dropped_and_counted(services, endpoint, tmp_path):
    wire = ["--run", RUN, "--mode", "client", "--connect", endpoint]
    settings = [f'env_id="{TOY_ENV}"', f'run_dir="{tmp_path}"', "torch_threads=1", "ppo.samples_per_update=100000",
                "intake_max_mib=64", "intake_source_mib_per_s=4.0"]
    services.start("router", ["router", "--listen", endpoint])
    learner = services.start("learner", ["learner", *wire, *[a for s in settings for a in ("--set", s)]])
    watcher = Watcher(RUN, endpoint)
    status = lambda: watcher.status("learner/learner")  # noqa: E731
    try:
        wait_until(status, 60, "the learner", services.logs)
        before = rss_mib(learner.pid)
        publisher = watcher.publisher(keys.rollout(RUN, "intruder"), "experience")
        for index in range(20):
            publisher.put(bytes([index]) * (8 * MIB))
        wait_until(lambda: status().get("dropped_payloads", 0) >= 15, 30, "the flood to be dropped", services.logs)
        time.sleep(1.0)
        grown = rss_mib(learner.pid) - before
        print(f"20 x 8 MiB from one source: {status()['dropped_payloads']} dropped, "
              f"{status().get('rejected')} rejected, learner RSS +{grown:.0f} MiB")
    finally:
        watcher.close()
    assert status()["dropped_mib"] >= 15 * 8
