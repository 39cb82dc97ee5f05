"""The shared training loop on the toy env with a real Learner: checkpoint cadence, resume point, stops."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import sys

import numpy as np
import pytest
import torch

from common.policy import Policy, PolicyConfig
from common.ppo.checkpoint import list_checkpoints, read_payload
from common.ppo.rollout import RolloutCollector
from common.ppo.training import Checkpoints, Hooks, LocalCollection, Training, env_seed, seed_everything
from common.ppo.update import Learner, PpoConfig
from common.ppo.vector_env import make_vector_env
from common.stop import StopSignal
from tests.toy_envs import TARGET_REACH_ID

ENV_ID = f"tests.toy_envs:{TARGET_REACH_ID}"
NUM_ENVS, SEGMENT = 2, 32
SAMPLES = NUM_ENVS * SEGMENT
PPO = PpoConfig(samples_per_update=SAMPLES, minibatch_size=32, epochs=1, learning_rate=1e-3)
SEED = 3


class Record(Hooks):
    """Every checkpoint and update, in the order the loop reports them."""

    def __init__(self, training: Training) -> None:
        self.training = training
        self.events: list[tuple[str, int]] = []
        self.metrics: list[dict[str, float]] = []

    def checkpointed(self, path) -> None:
        self.events.append(("checkpoint", int(path.stem.split("_")[1])))

    def updated(self, segments, metrics) -> None:
        self.events.append(("update", self.training.learner.update_count))
        self.metrics.append(metrics)


@contextlib.contextmanager
def local_training(directory, updates: int, every: int):
    """A Training over ``directory`` for ``updates`` updates, resumed when it holds a checkpoint, and its
    local source, seeded as ``planrl train --local`` seeds them."""
    seed_everything(SEED)
    envs = make_vector_env(ENV_ID, NUM_ENVS, asynchronous=False)
    try:
        policy = Policy.build(PolicyConfig(head_hidden=32, mlp_hidden=(32,)), envs.single_observation_space,
                              envs.single_action_space)
        training = Training(Learner(policy, PPO, "cpu", seed=SEED), Checkpoints(directory, every=every, keep=10),
                            total_steps=updates * SAMPLES)
        training.resume()
        seed = env_seed(SEED, training.learner.update_count, NUM_ENVS)
        yield training, LocalCollection(RolloutCollector(envs, policy, SEGMENT, seed=seed))
    finally:
        envs.close()


def saved(directory) -> list[int]:
    return [int(path.stem.split("_")[1]) for path in list_checkpoints(directory)]


@pytest.fixture
def stop():
    """A real StopSignal; the test process's own handlers come back afterwards."""
    handlers = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    yield StopSignal()
    signal.signal(signal.SIGTERM, handlers[0])
    signal.signal(signal.SIGINT, handlers[1])


def test_checkpoints_every_n_updates_and_at_the_end_then_resume_from_the_newest(tmp_path):
    with local_training(tmp_path, updates=5, every=2) as (training, source):
        record = Record(training)
        assert training.run(source, record, save_first=True) is False
        returns = list(training.recent_returns)
        weights = {name: value.clone() for name, value in training.learner.policy.state_dict().items()}
    # A due checkpoint is written before the update is reported (and its weights published).
    assert record.events == [("checkpoint", 0), ("update", 1), ("checkpoint", 2), ("update", 2), ("update", 3),
                             ("checkpoint", 4), ("update", 4), ("update", 5), ("checkpoint", 5)]
    assert saved(tmp_path) == [0, 2, 4, 5]
    assert [m["collect_steps_per_second"] > 0 for m in record.metrics] == [True] * 5
    assert "episode_route_completion" in record.metrics[-1] and "episode_return" in record.metrics[-1]
    assert returns

    with local_training(tmp_path, updates=8, every=2) as (training, source):
        learner = training.learner
        assert (learner.update_count, learner.env_steps) == (5, 5 * SAMPLES)
        assert list(training.recent_returns) == returns
        for name, value in learner.policy.state_dict().items():
            torch.testing.assert_close(value, weights[name], rtol=0, atol=0)
        assert source.collector.seed == SEED + 5 * NUM_ENVS  # fresh env seeds per resume point
        record = Record(training)
        training.run(source, record, save_first=True)  # version 5 is on disk already: not written again
    assert record.events == [("checkpoint", 6), ("update", 6), ("update", 7), ("checkpoint", 8), ("update", 8)]
    assert saved(tmp_path) == [0, 2, 4, 5, 6, 8]


def test_a_stop_between_updates_saves_the_version_reached(tmp_path, stop):
    with local_training(tmp_path, updates=100, every=10) as (training, source):
        class StopAtThree(Record):
            def updated(self, segments, metrics) -> None:
                super().updated(segments, metrics)
                if training.learner.update_count == 3:
                    stop.set("test")

        record = StopAtThree(training)
        assert training.run(source, record, stop) is True
    assert record.events == [("update", 1), ("update", 2), ("update", 3), ("checkpoint", 3)]
    assert saved(tmp_path) == [3]


def test_sigterm_inside_an_update_drops_it_and_saves_the_last_finished_one(tmp_path, stop):
    with local_training(tmp_path, updates=100, every=10) as (training, source):
        learner = training.learner

        def signal_after_a_minibatch_step(frame, event, arg) -> None:
            # The weights have moved once: a stop now leaves the learner half-way through the update.
            if event == "return" and frame.f_code.co_name == "_minibatch_step":
                sys.setprofile(None)
                os.kill(os.getpid(), signal.SIGTERM)

        class SignalInThirdUpdate(Record):
            finished: dict[str, torch.Tensor] = {}
            drops: list[tuple[int, int, str]] = []

            def updated(self, segments, metrics) -> None:
                super().updated(segments, metrics)
                self.finished = {name: value.clone() for name, value in learner.policy.state_dict().items()}

            @contextlib.contextmanager
            def phase(self, name):
                if name == "update" and learner.update_count == 2:
                    sys.setprofile(signal_after_a_minibatch_step)
                try:
                    yield
                finally:
                    sys.setprofile(None)

            def dropped(self, version, steps, reason) -> None:
                self.drops.append((version, steps, reason))

        record = SignalInThirdUpdate(training)
        assert training.run(source, record, stop) is True
    assert record.drops == [(2, SAMPLES, "SIGTERM")]
    assert record.events == [("update", 1), ("update", 2), ("checkpoint", 2)]
    assert saved(tmp_path) == [2]
    with local_training(tmp_path, updates=100, every=10) as (resumed, _):
        assert resumed.learner.update_count == 2
        for name, value in resumed.learner.policy.state_dict().items():
            torch.testing.assert_close(value, record.finished[name], rtol=0, atol=0)


def test_an_update_with_non_finite_results_is_dropped_and_the_previous_weights_stay(tmp_path):
    with local_training(tmp_path, updates=3, every=1) as (training, source):
        poisoned = {"left": 1}

        def poisoning(version):
            experience = source(version)
            if version == 1 and poisoned["left"]:
                poisoned["left"] -= 1
                # Finite, but beyond what float32 returns hold: the batch's returns overflow to infinity.
                experience.segments[0].rewards[:] = 3e38
            return experience

        class Drops(Record):
            drops: list[tuple[int, int, str]] = []

            def dropped(self, version, steps, reason) -> None:
                self.drops.append((version, steps, reason))
                self.kept = {name: value.clone() for name, value in training.learner.policy.state_dict().items()}

        record = Drops(training)
        with np.errstate(over="ignore", invalid="ignore"):  # the overflow is the point
            training.run(poisoning, record, save_first=True)
        assert training.nonfinite_updates == 1 and len(record.drops) == 1
        version, steps, reason = record.drops[0]
        assert (version, steps) == (1, SAMPLES) and "NaN or infinity in " in reason, reason
        assert [event for event in record.events if event[0] == "update"] == [("update", 1), ("update", 2),
                                                                              ("update", 3)]
    for path in list_checkpoints(tmp_path):
        _, payload = read_payload(path)
        assert all(bool(torch.isfinite(value).all()) for value in payload["learner"]["policy"].values()), path


def test_resume_skips_an_unreadable_newest_checkpoint_for_the_next_older(tmp_path):
    from common.ppo.training import NoReadableCheckpoint

    with local_training(tmp_path, updates=3, every=1) as (training, source):
        training.run(source, Record(training))
    newest = list_checkpoints(tmp_path)[-1]
    newest.write_bytes(newest.read_bytes()[:1000])  # a write cut short
    with local_training(tmp_path, updates=3, every=1) as (training, _):
        assert training.learner.update_count == 2
        assert len(training.unreadable) == 1 and str(newest) in training.unreadable[0]
        assert "cut short" in training.unreadable[0]
    for path in list_checkpoints(tmp_path):
        path.write_bytes(b"not a checkpoint at all")
    with pytest.raises(NoReadableCheckpoint, match="none of the 3 checkpoints") as refused:
        with local_training(tmp_path, updates=3, every=1):
            pass
    assert "weights_only" not in str(refused.value)


def test_a_new_run_starts_from_an_exported_policy_and_counts_on_from_its_steps(tmp_path):
    from common.ppo.checkpoint import export_policy, start_from_policy

    with local_training(tmp_path / "first", updates=3, every=1) as (training, source):
        training.run(source, Record(training))
        training.learner.learning_rate = 2.5e-4  # as the KL rule leaves it
        exported = export_policy(training.checkpoints.save(training.learner, training.recent_returns),
                                 tmp_path / "policy.pt")
        weights = {name: value.clone() for name, value in training.learner.policy.state_dict().items()}
        returns = list(training.recent_returns)

    with local_training(tmp_path / "second", updates=5, every=1) as (training, source):
        training.start_from(exported)
        learner = training.learner
        assert (learner.update_count, learner.env_steps, learner.learning_rate) == (3, 3 * SAMPLES, 2.5e-4)
        assert learner.optimizer.param_groups[0]["lr"] == 2.5e-4 and not learner.optimizer.state_dict()["state"]
        for name, value in learner.policy.state_dict().items():
            torch.testing.assert_close(value, weights[name], rtol=0, atol=0)
        assert list(training.recent_returns) == returns
        record = Record(training)
        training.run(source, record, save_first=True)
    assert record.events == [("checkpoint", 3), ("checkpoint", 4), ("update", 4), ("checkpoint", 5), ("update", 5)]
    assert saved(tmp_path / "second") == [3, 4, 5]

    with local_training(tmp_path / "third", updates=3, every=1) as (training, _):
        with pytest.raises(ValueError, match="learned from 192 env steps already, the run's budget is 192"):
            training.start_from(exported)
    other = Learner(Policy.build(PolicyConfig(head_hidden=16, mlp_hidden=(32,)), *training_spaces()), PPO, "cpu")
    with pytest.raises(ValueError, match=r"is not this run's \(policy.head_hidden: 32 -> 16\)"):
        start_from_policy(exported, other)
    same = Learner(Policy.build(PolicyConfig(head_hidden=32, mlp_hidden=(32,)), *training_spaces()), PPO, "cpu")
    with pytest.raises(ValueError, match=r"env.bev.size_px: None -> 96"):
        start_from_policy(exported, same, env={"bev": {"size_px": 96}})

    # A branch that sets a learning rate of its own starts at it, not at the rate the file's KL rule reached.
    branch = Learner(same.policy, dataclasses.replace(PPO, learning_rate=1e-5), "cpu")
    start_from_policy(exported, branch)
    assert branch.learning_rate == 1e-5 and branch.optimizer.param_groups[0]["lr"] == 1e-5
    assert branch.env_steps == 3 * SAMPLES


def training_spaces():
    envs = make_vector_env(ENV_ID, 1, asynchronous=False)
    try:
        return envs.single_observation_space, envs.single_action_space
    finally:
        envs.close()
