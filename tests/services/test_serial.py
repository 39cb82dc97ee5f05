"""The serial wiring of the service parts: versions advance, every checkpoint is evaluated once."""

from __future__ import annotations

import math

import pytest

from common.run_config import RunConfig
from services.serial import run_serial
from tests.services.conftest import TOY_ENV


@pytest.mark.slow
def test_serial_run_updates_and_evaluates_every_checkpoint(tmp_path):
    run = RunConfig.load(overrides=[f"env_id={TOY_ENV!r}", "total_steps=512", f"run_dir={str(tmp_path)!r}",
                                    'preset="small"', "ppo.samples_per_update=256"], gpu=False)
    store = run_serial(run, num_envs=2, segment_length=32, episodes=3)
    results = store.all()
    assert [r.step for r in results] == [0, 256, 512]
    assert [r.version for r in results] == [0, 1, 2]
    assert all(math.isfinite(r.metrics["mean_return"]) and r.metrics["episodes"] == 3 for r in results)
    assert store.best() is not None and (tmp_path / "evaluation" / "best.pt").is_file()
