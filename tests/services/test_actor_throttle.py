"""An actor with steps_per_version pauses for new weights, and resumes after version_wait_s without them;
with shares_ahead it collects that many more shares with the same weights before pausing."""

from __future__ import annotations

import pytest

from tests.services.conftest import TOY_ENV, Watcher, wait_until

RUN = "throttle"


@pytest.mark.parametrize("ahead", [0, 1])
def test_actor_pauses_after_its_share_then_resumes_after_the_wait_cap(services, endpoint, tmp_path, ahead):
    wire = ["--run", RUN, "--mode", "client", "--connect", endpoint]
    settings = [f'env_id="{TOY_ENV}"', f'run_dir="{tmp_path}"', "ppo.samples_per_update=100000", "torch_threads=1"]
    services.start("router", ["router", "--listen", endpoint])
    services.start("learner", ["learner", *wire, *[a for s in settings for a in ("--set", s)]])
    actor = ['actor_id="actor-0"', f'env_id="{TOY_ENV}"', "in_process=true", "segment_length=32", "num_envs=2",
             "steps_per_version=64", "version_wait_s=2.0", f"shares_ahead={ahead}"]
    services.start("actor-0", ["actor", *wire, *[a for s in actor for a in ("--set", s)]])
    watcher = Watcher(RUN, endpoint)
    status = lambda: watcher.status("actor/actor-0")  # noqa: E731
    try:
        # The learner never updates (it wants 100000 steps): 1 + ahead collects of 2 envs x 32 steps, a pause.
        collected = 64 * (1 + ahead)
        wait_until(lambda: status().get("waiting_for_weights") == 1, 60, "the actor to pause", services.logs)
        assert status()["env_steps"] == collected and status()["version"] == 0
        # No new weights within version_wait_s: it collects as much again and pauses again.
        wait_until(lambda: status().get("env_steps") == 2 * collected and status().get("waiting_for_weights") == 1,
                   30, "more shares after the wait cap", services.logs)
    finally:
        watcher.close()
