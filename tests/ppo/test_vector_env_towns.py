"""P env processes × K envs each, flattened into P·K slots; the rollout collector over K egos of a town."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode

from common.policy import Policy, PolicyConfig
from common.ppo.rollout import RolloutCollector
from common.ppo.segment import event_code
from common.ppo.vector_env import (
    DEFAULT_EGOS_PER_ENV,
    ProcessVectorEnv,
    concat_infos,
    egos_per_env,
    make_env_batch,
    make_vector_env,
)
from tests.toy_envs import TARGET_REACH_ID

TOY = f"tests.toy_envs:{TARGET_REACH_ID}"


def test_slots_are_the_batches_of_each_process_in_order():
    envs = make_vector_env(TOY, 2, {"arena_half_width": 1.05}, egos_per_env=3)
    batches = [make_env_batch(TOY, 3, {"arena_half_width": 1.05}) for _ in range(2)]
    try:
        assert isinstance(envs, ProcessVectorEnv) and envs.num_envs == 6
        assert envs.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
        observations, infos = envs.reset(seed=5)
        parts = [batch.reset(seed=5 + p) for p, batch in enumerate(batches)]  # process p gets seed + p
        np.testing.assert_array_equal(observations, np.concatenate([part[0] for part in parts]))
        rng = np.random.default_rng(0)
        ended = 0
        for _ in range(40):
            actions = rng.uniform(-1, 1, (6, 2)).astype(np.float32)
            got = envs.step(actions)
            wanted = [batch.step(actions[3 * p:3 * p + 3]) for p, batch in enumerate(batches)]
            for k in range(4):
                np.testing.assert_array_equal(got[k], np.concatenate([w[k] for w in wanted]))
            assert data_equivalence(got[4], concat_infos([w[4] for w in wanted], 3))
            ended += int((got[2] | got[3]).sum())
            if "final_obs" in got[4]:
                assert got[4]["_final_obs"].tolist() == (got[2] | got[3]).tolist()
        assert ended > 0
    finally:
        envs.close()
        for batch in batches:
            batch.close()


def test_vector_infos_are_joined_key_by_key_with_their_masks():
    first = {"a": np.array([1.0, 2.0]), "_a": np.array([True, True]),
             "final_info": {"event": np.array([None, "x"], object), "_event": np.array([False, True])},
             "_final_info": np.array([False, True])}
    second = {"b": np.array([3, 4]), "_b": np.array([False, True])}
    joined = concat_infos([first, second], 2)
    np.testing.assert_array_equal(joined["a"], [1.0, 2.0, 0.0, 0.0])
    np.testing.assert_array_equal(joined["_a"], [True, True, False, False])
    np.testing.assert_array_equal(joined["b"], [0, 0, 3, 4])
    np.testing.assert_array_equal(joined["_final_info"], [False, True, False, False])
    assert joined["final_info"]["event"].tolist() == [None, "x", None, None]


def test_a_dead_env_process_is_an_error_naming_it():
    envs = ProcessVectorEnv(TOY, 2, 2)
    try:
        envs.reset(seed=0)
        envs._processes[1].terminate()
        envs._processes[1].join()
        with pytest.raises(RuntimeError, match="env process 1 died"):
            envs.step(np.zeros((4, 2), np.float32))
    finally:
        envs.close(terminate=True)


def test_env_processes_of_a_killed_parent_exit_without_a_traceback():
    """kill -9 of an actor leaves its env processes reading a reset connection: they must go quietly."""
    with subprocess.Popen(
        [sys.executable, "-c", "import sys; from common.ppo.vector_env import ProcessVectorEnv\n"
         f"envs = ProcessVectorEnv({TOY!r}, 2, 1); envs.reset(seed=0)\n"
         "for pipe in envs._pipes: pipe.send(('step', envs.single_action_space.sample()[None]))\n"
         "print(*(p.pid for p in envs._processes), flush=True); sys.stdin.read()"],  # dies with answers unread
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    ) as parent:
        children = [int(pid) for pid in parent.stdout.readline().split()]
        assert len(children) == 2, parent.stderr.read()
        parent.kill()
        errors = parent.stderr.read()  # to EOF: every env process, which shares this pipe, has closed it
    assert "Traceback" not in errors, errors
    for pid in children:  # gone, or a zombie waiting for init to reap it
        status = Path(f"/proc/{pid}/status")
        assert not status.exists() or "\nState:\tZ" in status.read_text()


def test_the_collector_cuts_a_town_of_egos_into_one_segment_per_ego():
    # Short episodes of both kinds: blocked (terminated) at once for a slow start, or truncated at 12 steps.
    settings = dict(towns=["grid_small"], vehicles=[6, 7], pedestrians=[4, 5], episodes_per_town=4,
                    max_episode_steps=12, bev={"size_px": 96}, world={"rules": {"blocked_time": 0.3}})
    envs = make_vector_env("PlanRL/Town-v0", 1, settings, asynchronous=False, egos_per_env=3)
    torch.manual_seed(0)
    policy = Policy.build(PolicyConfig(encoder="compact", head_hidden=32, bf16_convolutions="off", channels_last=False),
                          envs.single_observation_space, envs.single_action_space)
    collector = RolloutCollector(envs, policy, 30, actor_id="test", seed=3)
    try:
        segments = collector.collect()
    finally:
        envs.close()
    assert [s.env_index for s in segments] == [0, 1, 2] and all(s.length == 30 for s in segments)
    assert envs.unwrapped.town_restarts >= 2  # four episodes ended: the town restarted, truncating the rest
    events = np.concatenate([s.events for s in segments])
    terminated = np.concatenate([s.terminated for s in segments])
    truncated = np.concatenate([s.truncated for s in segments])
    assert terminated.any() and truncated.any()
    assert np.all(events[terminated] == event_code("blocked")) and np.all(events[truncated] == event_code(None))
    for s in segments:
        assert np.all(s.truncation_values[s.truncated] != 0) and np.all(s.truncation_values[~s.truncated] == 0)
        # an episode's first observation stands still at its start: right after each end, speed 0
        for t in np.flatnonzero(s.terminated | s.truncated)[:-1]:
            if t + 1 < s.length:
                assert s.observations["measurements"][t + 1][4] == 0.0
    assert isinstance(gym.spec("PlanRL/Town-v0").vector_entry_point, str)


def test_envs_per_process_default_to_the_measured_count_only_for_shared_towns():
    assert egos_per_env("PlanRL/Town-v0") == DEFAULT_EGOS_PER_ENV == 8
    assert egos_per_env(TOY) == 1  # copies of an env without a vector entry point gain nothing together
    assert egos_per_env(TOY, 3) == 3 and egos_per_env("PlanRL/Town-v0", 1) == 1
