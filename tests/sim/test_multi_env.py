"""TownVectorEnv through gymnasium.make_vec on real SUMO: spaces, same-step autoreset, restarts, seeds."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.utils.passive_env_checker import check_obs, check_space
from gymnasium.vector import AutoresetMode
from gymnasium.wrappers.vector import RecordEpisodeStatistics

import common.sim  # noqa: F401  (registers PlanRL/Town-v0)
from common.sim.multi_env import TownVectorEnv
from common.sim.sumo.ego_vehicle import ego_id

SMALL = dict(towns=["grid_small"], vehicles=[6, 7], pedestrians=[4, 5], bev={"size_px": 48})


def make(egos=3, **fields):
    return gymnasium.make_vec("PlanRL/Town-v0", num_envs=egos, vectorization_mode="vector_entry_point",
                              **{**SMALL, **fields})


def random_steps(envs, steps, seed):
    envs.action_space.seed(seed)
    for _ in range(steps):
        yield envs.action_space.sample(), envs.step(envs.action_space.sample())


def test_make_vec_builds_a_town_of_egos_that_meets_the_gymnasium_contract():
    envs = make()
    try:
        assert isinstance(envs, TownVectorEnv) and envs.num_envs == 3
        assert envs.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
        check_space(envs.single_observation_space, "observation", lambda space: True)
        assert envs.observation_space["bev"].shape == (3, 15, 48, 48)
        assert envs.action_space.shape == (3, 2)
        observations, infos = envs.reset(seed=4)
        check_obs(observations, envs.observation_space, "reset")
        assert set(infos["town"]) == {"grid_small"} and infos["_town"].all()
        ids = [envs.egos[k].snapshot.vehicles.ids for k in range(3)]
        assert all(ego_id(k) not in ids[k] for k in range(3))  # never itself
        envs.action_space.seed(0)
        observations, rewards, terminated, truncated, infos = envs.step(envs.action_space.sample())
        check_obs(observations, envs.observation_space, "step")
        assert rewards.shape == terminated.shape == truncated.shape == (3,) and rewards.dtype == np.float64
        with pytest.raises(ValueError, match="one row per ego"):
            envs.step(np.zeros((2, 2), np.float32))
    finally:
        envs.close()


def test_an_ended_episode_restarts_in_the_same_step_while_the_others_go_on():
    # gymnasium's own episode statistics read the autoreset mode and agree with the egos' episode lengths
    envs = RecordEpisodeStatistics(make(egos=3, episodes_per_town=1000))
    try:
        envs.reset(seed=1)
        previous_steps = [0, 0, 0]
        seen_end = False
        for _, (observations, _, terminated, truncated, infos) in random_steps(envs, 120, seed=2):
            ended = terminated | truncated
            steps = [ego._steps for ego in envs.unwrapped.egos]
            for k in range(3):
                if ended[k]:
                    seen_end = True
                    assert infos["_episode"][k] and infos["episode"]["l"][k] == previous_steps[k] + 1
                    assert infos["_final_obs"][k] and infos["final_info"]["_event"][k]
                    assert infos["final_info"]["event"][k] is not None  # training ends on an event only
                    final = infos["final_obs"][k]
                    assert envs.single_observation_space.contains(final)
                    assert not np.array_equal(final["bev"], observations["bev"][k])
                    # the new episode: standing at its start, nothing driven yet
                    assert steps[k] == 0 and observations["measurements"][k][4] == 0.0
                    assert infos["distance_driven"][k] == 0.0 and infos["route_completion"][k] < 0.01
                else:
                    assert not infos.get("_final_obs", np.zeros(3, bool))[k]
                    assert steps[k] == previous_steps[k] + 1  # its episode went on
            previous_steps = steps
        assert seen_end, "random actions should end some episodes within 120 steps"
        assert envs.unwrapped.town_restarts == 1  # nothing restarted SUMO
    finally:
        envs.close()


def test_the_town_restarts_after_its_episodes_and_truncates_the_rest():
    envs = make(egos=3, episodes_per_town=2)
    try:
        envs.reset(seed=1)
        restarts = []
        for _, (_, _, terminated, truncated, infos) in random_steps(envs, 150, seed=2):
            if envs.town_restarts > len(restarts) + 1:
                restarts.append((terminated, truncated, infos))
        assert restarts, "two episodes should end within 150 steps"
        for terminated, truncated, infos in restarts:
            assert (terminated | truncated).all() and infos["_final_obs"].all()
            assert truncated[[infos["final_info"]["event"][k] is None for k in range(3)]].all()
    finally:
        envs.close()


def test_the_town_restarts_after_its_steps_whether_or_not_episodes_end():
    envs = make(egos=2, episodes_per_town=1000, town_steps=25)
    try:
        envs.reset(seed=1)
        for step, (_, (_, _, terminated, truncated, infos)) in enumerate(random_steps(envs, 60, seed=2), 1):
            assert envs.town_restarts == 1 + step // 25
            if step % 25 == 0:
                assert (terminated | truncated).all() and infos["_final_obs"].all()
    finally:
        envs.close()


def rollout(envs, seed):
    observations, infos = envs.reset(seed=seed)
    data = [observations, infos]
    for action, result in random_steps(envs, 40, seed=seed):
        data += [action, *result]
    return data


def test_a_seed_replays_the_same_egos():
    envs = make(egos=2, episodes_per_town=3)
    try:
        first, again = rollout(envs, 7), rollout(envs, 7)
        assert envs.town_restarts >= 2
        assert data_equivalence(first, again)
        assert not data_equivalence(first[0], rollout(envs, 8)[0])
    finally:
        envs.close()


def test_evaluation_and_next_step_autoreset_are_refused():
    with pytest.raises(ValueError, match="evaluate with PlanRLEnv"):
        TownVectorEnv(2, mode="eval", suite="procedural_smoke")
    with pytest.raises(ValueError, match="SAME_STEP"):
        TownVectorEnv(2, autoreset_mode=AutoresetMode.NEXT_STEP)


def test_a_town_of_egos_draws_its_towns_as_a_single_ego_env_does(tmp_path):
    """towns = ["carla"] goes through the same draw (common.sim.training_towns): without the maps, the same error."""
    envs = make(egos=2, towns=["carla"], carla_dir=str(tmp_path))
    try:
        with pytest.raises(ValueError, match='training towns "carla" need the CARLA maps'):
            envs.reset(seed=0)
    finally:
        envs.close()
