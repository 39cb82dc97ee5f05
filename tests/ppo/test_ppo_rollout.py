import gymnasium as gym
import numpy as np
import pytest
import torch

from common.policy import Policy, PolicyConfig
from common.ppo.batch import batch_from_segments
from common.ppo.rollout import RolloutCollector
from common.ppo.segment import event_code
from common.ppo.update import PpoConfig
from common.ppo.vector_env import make_vector_env
from tests.toy_envs import MAX_STEPS, STEP_SCALE, TARGET_REACH_BEV_ID, TARGET_REACH_ID


def collector_for(env_id, num_envs, length, asynchronous=False, reuse_buffers=False, egos_per_env=1, **env_kwargs):
    envs = make_vector_env(f"tests.toy_envs:{env_id}", num_envs, env_kwargs, asynchronous, egos_per_env)
    torch.manual_seed(0)
    policy = Policy.build(PolicyConfig(head_hidden=32, bf16_convolutions="off"), envs.single_observation_space, envs.single_action_space)
    return RolloutCollector(envs, policy, length, actor_id="test", seed=3, reuse_buffers=reuse_buffers), policy


@pytest.mark.parametrize("processes, egos", [(3, 1), (2, 2)], ids=["one vector env", "env processes stepped apart"])
def test_segments_record_steps_episode_ends_events_and_truncation_values(processes, egos):
    # A small arena makes the random initial policy leave it sometimes: a "collision" event. Two env
    # processes of two envs each: the collector acts for one process while the other steps.
    collector, policy = collector_for(TARGET_REACH_ID, processes, 40, asynchronous=egos > 1, egos_per_env=egos,
                                      arena_half_width=1.05)
    first, second = collector.collect(), collector.collect()
    collector.envs.close()
    assert [s.env_index for s in first] == list(range(processes * egos)) and {s.sequence for s in first} == {0} and {s.sequence for s in second} == {1}
    assert all(s.actor_id == "test" and s.length == 40 and s.observations["obs"].shape == (40, 4) for s in first)
    segments = first + second
    events = np.concatenate([s.events for s in segments])
    terminated = np.concatenate([s.terminated for s in segments])
    truncated = np.concatenate([s.truncated for s in segments])
    assert (events == event_code("collision")).any(), "the small arena should have produced a collision"
    assert np.all(terminated[events != 0]) and truncated.any()
    for s in segments:
        # The final observation of a truncated episode: the last observation moved by the last action.
        for t in np.flatnonzero(s.truncated):
            action = policy.action_low.numpy() + s.unit_actions[t] * (policy.action_high - policy.action_low).numpy()
            final = s.observations["obs"][t].copy()
            final[:2] += STEP_SCALE * action
            assert s.truncation_values[t] == pytest.approx(float(policy.predict_value(final[None])[0]), abs=1e-5)
        assert np.all(s.truncation_values[~s.truncated] == 0)
        # Each recorded log-prob and value is the policy's for that observation and unit action.
        scored = policy.evaluate(s.observations, torch.from_numpy(s.unit_actions))
        np.testing.assert_allclose(scored.log_prob.detach().numpy(), s.log_probs, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(scored.value.detach().numpy(), s.values, rtol=1e-5, atol=1e-5)
        assert len(s.episode_returns) == int((s.terminated | s.truncated).sum())
        assert np.all(s.episode_lengths <= MAX_STEPS)
    # The bootstrap value of segment 1 is the value of segment 2's first observation.
    for a, b in zip(first, second):
        assert a.bootstrap_value == pytest.approx(float(policy.predict_value(b.observations["obs"][:1])[0]), abs=1e-6)
    episodes = sum(len(s.episode_returns) for s in segments)
    assert sum(s.event_counts["collision"] for s in segments) == int((events != 0).sum())
    assert episodes == int((terminated | truncated).sum())
    batch = batch_from_segments(segments, PpoConfig())
    assert batch.prior_mask[:, 0].sum() > 0


def test_episode_end_info_is_averaged_for_the_training_log():
    collector, _ = collector_for(TARGET_REACH_ID, 2, 30)
    segments = collector.collect()
    info = collector.pop_episode_info()
    collector.envs.close()
    assert sum(len(s.episode_returns) for s in segments) > 0
    # The toy env reports route_completion, not distance_driven: only what an env reports is averaged.
    assert set(info) == {"route_completion"} and 0.0 <= info["route_completion"] <= 1.0
    assert collector.pop_episode_info() == {}, "a second call has no new episodes to average"


def test_dict_observations_in_spawned_env_processes():
    collector, _ = collector_for(TARGET_REACH_BEV_ID, 2, 4, asynchronous=True)
    try:
        segments = collector.collect()
    finally:
        collector.envs.close()
    assert segments[0].observations["bev"].shape == (4, 15, 144, 144)
    assert segments[0].observations["bev"].dtype == np.uint8 and segments[0].observations["bev"].max() == 255
    assert segments[1].observations["measurements"].shape == (4, 6)


def test_next_step_autoreset_envs_are_refused():
    envs = gym.vector.SyncVectorEnv([lambda: gym.make(TARGET_REACH_ID)])
    policy = Policy.build(PolicyConfig(), envs.single_observation_space, envs.single_action_space)
    with pytest.raises(ValueError, match="SAME_STEP"):
        RolloutCollector(envs, policy, 4)
    envs.close()


def test_reused_buffers_give_the_same_segments_and_are_overwritten_by_the_next_collect():
    def collect_twice(reuse_buffers):
        collector, _ = collector_for(TARGET_REACH_BEV_ID, 2, 5, reuse_buffers=reuse_buffers)
        try:
            first = collector.collect()
            copies = [s.observations["bev"].copy() for s in first]
            second = collector.collect()
        finally:
            collector.envs.close()
        return first, copies, second

    first, copies, second = collect_twice(reuse_buffers=True)
    fresh_first, _, fresh_second = collect_twice(reuse_buffers=False)
    for a, b in zip(copies + [s.observations["bev"] for s in second],
                    [s.observations["bev"] for s in fresh_first + fresh_second], strict=True):
        np.testing.assert_array_equal(a, b)
    assert np.shares_memory(first[0].observations["bev"], second[0].observations["bev"])
    assert not np.array_equal(first[0].observations["bev"], copies[0]), "the next collect wrote into the same buffer"


def test_an_env_process_that_dies_while_its_part_steps_is_named():
    collector, _ = collector_for(TARGET_REACH_ID, 2, 6, asynchronous=True, egos_per_env=2)
    try:
        collector.collect()
        collector.envs._processes[1].terminate()
        with pytest.raises(RuntimeError, match="env process 1 died"):
            collector.collect()
    finally:
        collector.envs.close(terminate=True)
