"""Checkpoints record their preset and BEV settings; load_policy rebuilds either network and explains a
mismatched env; checkpoints written before presets were recorded still load."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from common.config import from_dict
from common.policy.compact_cnn import CompactCnn
from common.policy.roach_cnn import RoachCnn
from common.ppo.checkpoint import checkpoint_preset, load_policy, observation_settings, read_payload, save_checkpoint
from common.ppo.update import Learner
from common.presets import get_preset
from common.sim.env import EnvConfig

ACTIONS = gym.spaces.Box(np.array([-3.2, -3.5], np.float32), np.array([3.5, 3.5], np.float32))


def spaces_for(size: int) -> gym.spaces.Dict:
    return gym.spaces.Dict(bev=gym.spaces.Box(0, 255, (15, size, size), np.uint8),
                           measurements=gym.spaces.Box(-np.inf, np.inf, (6,), np.float32))


def write(tmp_path, name: str, env: dict) -> tuple[Learner, bytes]:
    preset = get_preset(name)
    size = from_dict(EnvConfig, env).bev.size_px
    torch.manual_seed(0)
    from common.policy import Policy

    learner = Learner(Policy.build(preset.policy, spaces_for(size), ACTIONS), preset.ppo, "cpu")
    path = save_checkpoint(tmp_path / name, learner, extra={"train_config": {"env": env}}, preset=name, env=env)
    return learner, path.read_bytes()


def test_a_compact_checkpoint_rebuilds_its_96_px_env_and_network(tmp_path):
    env = {"towns": ["grid_small"], **get_preset("compact").env_settings("PlanRL/Town-v0")}
    learner, data = write(tmp_path, "compact", env)
    assert checkpoint_preset(data) == "compact"
    settings = observation_settings(data)
    assert settings == {"bev": env["bev"]}  # the BEV only, not the training towns
    rebuilt = from_dict(EnvConfig, settings).bev
    assert (rebuilt.size_px, rebuilt.pixels_per_metre, rebuilt.ego_from_bottom_px) == (96, 2.5, 20)
    policy = load_policy(data, spaces_for(rebuilt.size_px), ACTIONS)
    assert isinstance(policy.trunk, CompactCnn)
    for key, value in learner.policy.state_dict().items():
        torch.testing.assert_close(policy.state_dict()[key], value)


def test_a_paper_checkpoint_records_no_bev_change_and_builds_roachs_network(tmp_path):
    _, data = write(tmp_path, "paper", {"towns": ["grid_small"]})
    assert checkpoint_preset(data) == "paper" and observation_settings(data) == {}
    assert type(load_policy(data, spaces_for(192), ACTIONS).trunk) is RoachCnn


@pytest.mark.parametrize(("name", "wrong_size", "hint"), [("compact", 192, "'size_px': 96"), ("paper", 96, "defaults")])
def test_a_checkpoint_in_the_wrong_env_says_which_settings_it_needs(tmp_path, name, wrong_size, hint):
    env = get_preset(name).env_settings("PlanRL/Town-v0")
    _, data = write(tmp_path, name, env)
    with pytest.raises(ValueError, match=f"preset {name}.*{hint}"):
        load_policy(data, spaces_for(wrong_size), ACTIONS)


def test_a_checkpoint_from_before_presets_still_loads(tmp_path):
    _, data = write(tmp_path, "paper", {})
    payload = {**read_payload(data)[1], "format": 1}  # the layout of format 1, which files had then
    for key in ("preset", "observation"):
        del payload[key]
    del payload["policy_config"]["encoder"]
    old = tmp_path / "old.pt"
    torch.save(payload, old)
    assert checkpoint_preset(old) == "" and observation_settings(old) == {}
    assert type(load_policy(old, spaces_for(192), ACTIONS).trunk) is RoachCnn
    # one whose run had set a BEV of its own names it in the run config kept in extra
    payload["extra"] = {"learner_config": {"env": {"bev": {"size_px": 144}}}}
    torch.save(payload, old)
    assert observation_settings(old) == {"bev": {"size_px": 144}}
