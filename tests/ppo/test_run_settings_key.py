"""One key for the run's settings in checkpoints; the keys of earlier checkpoints are still read."""

from __future__ import annotations

from pathlib import Path

import pytest

from common.ppo.checkpoint import RUN_SETTINGS, observation_settings, run_settings
from services.drivers import read_checkpoint

MODEL = Path(__file__).resolve().parents[2] / "models" / "planrl-compact.pt"


@pytest.mark.parametrize("key", [RUN_SETTINGS, "train_config", "learner_config"])
def test_the_run_settings_are_found_under_the_key_and_the_earlier_ones(key):
    settings = {"env_id": "PlanRL/Town-v0", "env": {"bev": {"size_px": 144}}}
    extra = {key: settings, "recent_returns": [1.0]}
    assert run_settings(extra) == settings
    assert observation_settings({"extra": extra}) == {"bev": {"size_px": 144}}


def test_the_current_key_wins_over_an_earlier_one():
    assert run_settings({"learner_config": {"env_id": "old"}, RUN_SETTINGS: {"env_id": "new"}}) == {"env_id": "new"}
    assert run_settings({"recent_returns": []}) == {}


@pytest.mark.skipif(not MODEL.is_file(), reason="the shipped model is not in this checkout")
def test_the_shipped_model_written_under_train_config_still_reads():
    checkpoint = read_checkpoint(MODEL)
    assert checkpoint.env_id == "PlanRL/Town-v0" and checkpoint.env["action_mode"] == "plan"
    assert checkpoint.env["bev"]["size_px"] == 96 and checkpoint.run["preset"] == "compact"
