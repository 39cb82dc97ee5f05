"""planrl collect records the policy's own BEV, or a preset's, and says which in every file."""

from __future__ import annotations

import gymnasium
import pytest

import common.sim  # noqa: F401  (registers PlanRL/Town-v0)
from common.data import DrivingDataset
from common.env_id import DEFAULT_ENV_ID
from common.policy import Policy
from common.ppo.checkpoint import save_checkpoint
from common.ppo.update import Learner
from common.presets import get_preset
from services.cli import main as cli

SHORT = ["--town", "grid_small", "--episodes", "1", "--steps", "2", "--no-progress"]


def collect(capsys, *argv) -> tuple[int, str]:
    status = cli(["collect", *map(str, argv)])
    captured = capsys.readouterr()
    return status, captured.out + captured.err


@pytest.fixture(scope="module")
def compact_checkpoint(tmp_path_factory):
    """A compact-preset checkpoint as the learner writes one: the preset and its BEV recorded."""
    preset = get_preset("compact")
    settings = preset.env_settings(DEFAULT_ENV_ID)
    env = gymnasium.make(DEFAULT_ENV_ID, **settings)
    spaces = env.observation_space, env.action_space
    env.close()
    learner = Learner(Policy.build(preset.policy, *spaces), preset.ppo, "cpu", seed=0)
    return save_checkpoint(tmp_path_factory.mktemp("run"), learner, preset="compact", env=settings,
                           extra={"train_config": {"preset": "compact", "env": settings}})


@pytest.mark.slow
@pytest.mark.parametrize("preset, size, resolution", [(None, 192, 5.0), ("compact", 96, 2.5)])
def test_the_scripted_expert_records_the_papers_bev_unless_a_preset_names_another(capsys, tmp_path, preset, size,
                                                                                  resolution):
    chosen = ["--preset", preset] if preset else []
    status, text = collect(capsys, "--policy", "scripted", *SHORT, *chosen, "--out", tmp_path)
    assert status == 0, text
    assert f"recording a {size} px BEV at {resolution:g} px/m (preset {preset or 'paper'})" in text
    data = DrivingDataset(tmp_path)
    assert data[0]["bev"].shape == (15, size, size)
    attributes = data.attributes(0)
    assert attributes["preset"] == (preset or "paper")
    assert attributes["bev"]["size_px"] == size and attributes["bev"]["pixels_per_metre"] == resolution


@pytest.mark.slow
def test_a_checkpoint_records_the_bev_it_was_trained_on(capsys, tmp_path, compact_checkpoint):
    status, text = collect(capsys, "--policy", compact_checkpoint, *SHORT, "--out", tmp_path)
    assert status == 0, text
    data = DrivingDataset(tmp_path)
    assert data[0]["bev"].shape == (15, 96, 96)
    assert data.attributes(0)["preset"] == "compact" and data.attributes(0)["bev"]["ego_from_bottom_px"] == 20


def test_a_preset_whose_bev_the_checkpoint_cannot_read_is_refused(capsys, tmp_path, compact_checkpoint):
    status, text = collect(capsys, "--policy", compact_checkpoint, *SHORT, "--preset", "paper", "--out", tmp_path)
    assert status == 2 and "--preset paper draws a 192 px BEV" in text and "trained on 96 px" in text
    assert "Traceback" not in text and not tmp_path.joinpath("index.json").exists()
    status, text = collect(capsys, "--policy", "scripted", *SHORT, "--preset", "tiny", "--out", tmp_path)
    assert status == 2 and "--preset: unknown preset 'tiny'; one of paper, compact, small" in text
