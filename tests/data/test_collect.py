"""planrl collect and the DrivingDataset: what is recorded is what the env and the policy produced.

The fast test records two short episodes on grid_small with a checkpoint made here, then checks every
field read back through the Dataset against an independent replay: the same seed and the recorded
actions on a fresh env give the same observations, trajectories, controls and rewards, and the same
policy on the read-back observations gives the recorded value, Beta parameters, features and action.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from common.data import DrivingDataset
from common.data.episode_file import ego_frame
from common.data.index import new_index, write_index
from common.data.recorder import PolicyExpert, ScriptedExpert, record_episode
from common.policy import Policy, PolicyConfig
from common.policy import beta as beta_dist
from common.ppo.checkpoint import load_policy, save_checkpoint
from common.ppo.update import Learner, PpoConfig
from common.sim.env import PlanRLEnv

STEPS = 3
ENV = {"towns": ["grid_small"], "vehicles": [6, 7], "pedestrians": [4, 5], "max_episode_steps": STEPS}


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    env = PlanRLEnv(**ENV)
    try:
        torch.manual_seed(3)
        policy = Policy.build(PolicyConfig(), env.observation_space, env.action_space)
        learner = Learner(policy, PpoConfig(), "cpu")
        return save_checkpoint(tmp_path_factory.mktemp("checkpoint"), learner,
                               extra={"train_config": {"env": {"action_mode": "plan"}}})
    finally:
        env.close()


@pytest.mark.slow
def test_every_recorded_field_reads_back_as_driven(tmp_path, checkpoint):
    env = PlanRLEnv(**ENV)
    try:
        policy = load_policy(checkpoint, env.observation_space, env.action_space)
        index = new_index({"policy": str(checkpoint)})
        for episode, seed in enumerate((11, 12)):
            name = f"episode_{episode:04d}"
            record = record_episode(env, PolicyExpert(policy, sample=False), tmp_path / f"{name}.h5", seed,
                                    {"policy": str(checkpoint), "policy_run_config": {"env": {}}})
            index["entries"][name] = {"key": episode, "file": f"{name}.h5", "status": "done", "record": record}
        write_index(tmp_path, index)

        data = DrivingDataset(tmp_path, history=2)
        assert len(data) == 2 * STEPS
        assert {"value", "beta_alpha", "beta_beta", "features"} <= set(data.fields)
        for number, seed in enumerate((11, 12)):
            attributes = data.attributes(number)
            assert attributes["seed"] == seed and attributes["town"] == "grid_small"
            assert attributes["action_mode"] == "plan" and attributes["policy"] == str(checkpoint)
            assert attributes["record"]["steps"] == STEPS
            items = [data[number * STEPS + t] for t in range(STEPS)]
            _replay_matches(env, policy, seed, items)
    finally:
        env.close()


def _replay_matches(env, policy, seed, items):
    observation, _ = env.reset(seed=seed)
    total = 0.0
    for t, item in enumerate(items):
        assert item["step"] == t
        # history: frames t-2 .. t, the first frame repeated before the episode starts
        assert item["bev"].shape == (3, 15, 192, 192)
        np.testing.assert_array_equal(item["bev"][-1].numpy(), observation["bev"])
        np.testing.assert_array_equal(item["measurements"][-1].numpy(), observation["measurements"])
        if t == 0:
            np.testing.assert_array_equal(item["bev"][0].numpy(), observation["bev"])
        batch = {key: value[None] for key, value in observation.items()}
        with torch.inference_mode():
            alpha, beta, value = policy(batch)
            features = policy.features(batch)
        np.testing.assert_array_equal(item["beta_alpha"].numpy(), alpha[0].numpy())
        np.testing.assert_array_equal(item["beta_beta"].numpy(), beta[0].numpy())
        np.testing.assert_array_equal(item["value"].numpy(), value[0].numpy())
        np.testing.assert_array_equal(item["features"].numpy(), features[0].numpy())
        assert item["features"].shape == (256,)
        mode = beta_dist.to_action(beta_dist.mode(alpha, beta), policy.action_low, policy.action_high)
        np.testing.assert_array_equal(item["action"].numpy(), mode[0].numpy())
        if t == 0:  # the deterministic action is Policy.act's
            np.testing.assert_allclose(item["action"].numpy(), policy.act(batch, deterministic=True).action[0])

        ego = env.snapshot.ego
        np.testing.assert_array_equal(item["speed"].numpy(), np.float32(ego.speed))
        np.testing.assert_array_equal(item["ego_pose"].numpy(), np.array([ego.x, ego.y, ego.yaw], np.float32))
        observation, reward, terminated, truncated, info = env.step(item["action"].numpy())
        total += reward
        np.testing.assert_array_equal(item["trajectory"].numpy(), ego_frame(info["trajectory"], ego.x, ego.y, ego.yaw))
        # the plan starts at the ego: its first point is the origin of the ego frame, heading ahead
        assert np.abs(item["trajectory"][0, :3].numpy()).max() < 0.05
        np.testing.assert_array_equal(item["control"].numpy(), info["control"])
        np.testing.assert_array_equal(item["reward"].numpy(), np.float32(reward))
        np.testing.assert_array_equal(item["route_progress"].numpy(), np.float32(info["route_completion"]))
        assert item["event"] == (info["event"] or "")
        assert (terminated or truncated) == (t == len(items) - 1)


def test_control_mode_records_no_trajectory_and_scripted_no_policy_fields(tmp_path):
    env = PlanRLEnv(**{**ENV, "action_mode": "control"})
    try:
        record_episode(env, ScriptedExpert(env), tmp_path / "episode_0000.h5", 5, {"policy": "scripted"})
    finally:
        env.close()
    index = new_index({})
    index["entries"]["episode_0000"] = {"key": 0, "file": "episode_0000.h5", "status": "done"}
    write_index(tmp_path, index)
    data = DrivingDataset(tmp_path)
    assert data[0]["trajectory"].shape == (0, 4)
    assert "features" not in data.fields and "value" not in data.fields
    assert [path.name for path in tmp_path.iterdir() if path.suffix == ".tmp"] == []
    with pytest.raises(ValueError, match="not in every file"):
        DrivingDataset(tmp_path, fields=("bev", "features"))
    with pytest.raises(IndexError, match="outside"):
        data[STEPS]
