"""The serial wiring of the service parts: versions advance, every checkpoint is evaluated once."""

from __future__ import annotations

import math

import pytest

from services.serial import run_serial
from tests.services.conftest import TOY_ENV


@pytest.mark.slow
def test_serial_run_updates_and_evaluates_every_checkpoint(tmp_path):
    store = run_serial(TOY_ENV, total_steps=512, run_dir=tmp_path, num_envs=2, segment_length=32,
                       samples_per_update=256, episodes=3)
    results = store.all()
    assert [r.step for r in results] == [0, 256, 512]
    assert [r.version for r in results] == [0, 1, 2]
    assert all(math.isfinite(r.metrics["mean_return"]) and r.metrics["episodes"] == 3 for r in results)
    assert store.best() is not None and (tmp_path / "evaluation" / "best.pt").is_file()
