"""The evaluator process opens only checkpoints inside its run's checkpoint folder, and names its own copy
of the best one (the learner prunes its file a few versions later)."""

from __future__ import annotations

import os
import time

import torch

from common.policy import Policy, PolicyConfig
from common.ppo.checkpoint import save_checkpoint
from common.ppo.update import Learner, PpoConfig
from common.ppo.vector_env import EnvFactory
from common.wire import keys
from common.wire.codec import encode
from common.wire.schema import CheckpointAnnouncement
from services.results import query_results
from tests.services.conftest import TOY_ENV, Watcher, wait_until

RUN = "evalpaths"


def test_announcements_outside_the_checkpoint_folder_are_refused(services, endpoint, tmp_path):
    run_dir = tmp_path / "run"
    torch.manual_seed(0)
    probe = EnvFactory(TOY_ENV)()
    learner = Learner(Policy.build(PolicyConfig(), probe.observation_space, probe.action_space), PpoConfig(), "cpu")
    probe.close()
    good = save_checkpoint(run_dir / "checkpoints", learner)
    outside = tmp_path / "elsewhere" / "checkpoint_000000007.pt"
    outside.parent.mkdir()
    outside.write_bytes(good.read_bytes())
    (run_dir / "checkpoints" / "checkpoint_000000009.pt").symlink_to(outside)
    wire = ["--run", RUN, "--mode", "client", "--connect", endpoint]
    services.start("router", ["router", "--listen", endpoint])
    services.start("evaluator", ["evaluator", *wire, "--set", f'env_id="{TOY_ENV}"',
                                 "--set", f'results_dir="{run_dir / "evaluation"}"', "--set", "in_process=true",
                                 "--set", "episodes=2", "--set", "num_envs=1"])
    watcher = Watcher(RUN, endpoint)
    evaluator = lambda: watcher.status("evaluator/evaluator")  # noqa: E731
    announced = {
        1: "/etc/hostname",
        2: str(outside),
        3: str(run_dir / "checkpoints" / ".." / ".." / "elsewhere" / "checkpoint_000000007.pt"),
        4: str(run_dir / "checkpoints" / "checkpoint_000000009.pt"),  # a symlink out of the folder
        5: str(good),
    }
    try:
        wait_until(lambda: evaluator().get("idle") == 1, 60, "the evaluator", services.logs)
        for step, path in announced.items():
            payload = encode(CheckpointAnnouncement(step, step, path, time.time()))
            watcher.session.put(keys.checkpoint(RUN, step), payload)
        results = wait_until(lambda: query_results(watcher.session, RUN, timeout=2.0), 60, "a result", services.logs)
        wait_until(lambda: evaluator().get("rejected", 0) >= 4, 10, "four refusals", services.logs)
        best = query_results(watcher.session, RUN, "best", timeout=5.0)
    finally:
        watcher.close()
    assert [r.step for r in results] == [5]
    assert best[0].checkpoint == os.path.abspath(run_dir / "evaluation" / "best.pt")
    assert (run_dir / "evaluation" / "best.pt").read_bytes() == good.read_bytes()
    log = services.log("evaluator")
    assert "/etc/hostname" in log and "is not a checkpoint file inside" in log
