"""An actor with steps_per_version pauses for new weights, and resumes after version_wait_s without them."""

from __future__ import annotations

from tests.services.conftest import TOY_ENV, Watcher, wait_until

RUN = "throttle"


def test_actor_pauses_after_its_share_then_resumes_after_the_wait_cap(services, endpoint, tmp_path):
    wire = ["--run", RUN, "--mode", "client", "--connect", endpoint]
    settings = [f'env_id="{TOY_ENV}"', f'run_dir="{tmp_path}"', "ppo.samples_per_update=100000", "torch_threads=1"]
    services.start("router", ["router", "--listen", endpoint])
    services.start("learner", ["learner", *wire, *[a for s in settings for a in ("--set", s)]])
    actor = ['actor_id="actor-0"', f'env_id="{TOY_ENV}"', "in_process=true", "segment_length=32", "num_envs=2",
             "steps_per_version=64", "version_wait_s=2.0"]
    services.start("actor-0", ["actor", *wire, *[a for s in actor for a in ("--set", s)]])
    watcher = Watcher(RUN, endpoint)
    status = lambda: watcher.status("actor/actor-0")  # noqa: E731
    try:
        # The learner never updates (it wants 100000 steps): one collect of 2 envs x 32 steps, then a pause.
        wait_until(lambda: status().get("waiting_for_weights") == 1, 60, "the actor to pause", services.logs)
        assert status()["env_steps"] == 64 and status()["version"] == 0
        # No new weights within version_wait_s: it collects another share and pauses again.
        wait_until(lambda: status().get("env_steps") == 128 and status().get("waiting_for_weights") == 1, 30,
                   "a second share after the wait cap", services.logs)
    finally:
        watcher.close()
