import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from common.config import to_dict
from common.ppo import checkpoint
from common.ppo.batch import batch_from_segments
from common.ppo.checkpoint import (
    CheckpointReadError,
    latest_checkpoint,
    list_checkpoints,
    load_checkpoint,
    save_checkpoint,
)
from common.ppo.update import Learner, PpoConfig
from common.wire.tensors import policy_from_bytes
from tests.ppo.segment_factory import make_segment
from tests.ppo.test_ppo_learner import ACTIONS, OBSERVATIONS, small_policy

CONFIG = PpoConfig(epochs=3, minibatch_size=32, learning_rate=1e-3)


def batch(number: int):
    return batch_from_segments([make_segment(48, env_index=i, seed=number, ends=(20,), events={20: "collision"}) for i in range(2)], CONFIG)


def weights(learner: Learner) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in learner.policy.state_dict().items()}


def test_resumed_learner_makes_the_same_next_update(tmp_path):
    original = Learner(small_policy(seed=0), CONFIG, "cpu", seed=7)
    original.update(batch(1))
    save_checkpoint(tmp_path, original, extra={"note": "after one update"})
    draw_after_save = torch.rand(3)
    metrics = original.update(batch(2))

    resumed = Learner(small_policy(seed=99), CONFIG, "cpu", seed=123)  # different init and shuffling seed
    extra = load_checkpoint(latest_checkpoint(tmp_path), resumed)
    assert extra == {"note": "after one update"}
    torch.testing.assert_close(torch.rand(3), draw_after_save)  # global RNG restored
    resumed_metrics = resumed.update(batch(2))
    for name, value in weights(original).items():
        torch.testing.assert_close(weights(resumed)[name], value, rtol=0, atol=0)
    assert resumed_metrics["loss/total"] == metrics["loss/total"]
    assert (resumed.update_count, resumed.env_steps, resumed.learning_rate) == (2, original.env_steps, original.learning_rate)


KILLED_RUN = textwrap.dedent(
    """
    import os, signal, sys
    from common.ppo.checkpoint import save_checkpoint
    from common.ppo.update import Learner
    from tests.ppo.test_ppo_checkpoint import CONFIG, batch
    from tests.ppo.test_ppo_learner import small_policy
    learner = Learner(small_policy(seed=0), CONFIG, "cpu", seed=7)
    learner.update(batch(1))
    save_checkpoint(sys.argv[1], learner)
    os.kill(os.getpid(), signal.SIGKILL)
    """
)


def test_save_kill_resume_equals_an_uninterrupted_run(tmp_path):
    result = subprocess.run([sys.executable, "-c", KILLED_RUN, str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert result.returncode == -9, result.stderr
    uninterrupted = Learner(small_policy(seed=0), CONFIG, "cpu", seed=7)
    uninterrupted.update(batch(1))
    uninterrupted.update(batch(2))
    resumed = Learner(small_policy(seed=5), CONFIG, "cpu", seed=0)
    load_checkpoint(latest_checkpoint(tmp_path), resumed)
    resumed.update(batch(2))
    for name, value in weights(uninterrupted).items():
        torch.testing.assert_close(weights(resumed)[name], value, rtol=0, atol=0)


def test_only_the_newest_checkpoints_are_kept(tmp_path):
    learner = Learner(small_policy(), CONFIG, "cpu")
    for update in range(5):
        learner.update_count = update
        save_checkpoint(tmp_path, learner, keep=2)
    assert [p.name for p in list_checkpoints(tmp_path)] == ["checkpoint_000000003.pt", "checkpoint_000000004.pt"]
    assert latest_checkpoint(tmp_path / "missing") is None


def test_a_crash_while_writing_leaves_the_previous_checkpoints_intact(tmp_path, monkeypatch):
    learner = Learner(small_policy(), CONFIG, "cpu")
    save_checkpoint(tmp_path, learner)
    learner.update_count = 1

    def crash(payload, stream):
        stream.write(b"half a file")
        raise OSError("disk full")

    monkeypatch.setattr(checkpoint.torch, "save", crash)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(tmp_path, learner)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint_000000000.pt"]


def test_loading_refuses_arbitrary_objects(tmp_path):
    path = tmp_path / "checkpoint_000000001.pt"
    torch.save({"format": 1, "learner": {}, "rng": {}, "extra": {"evil": Learner}}, path)
    with pytest.raises(CheckpointReadError, match="objects other than tensors and plain data") as refused:
        load_checkpoint(path, Learner(small_policy(), CONFIG, "cpu"))
    assert str(path) in str(refused.value) and "weights_only" not in str(refused.value)


@pytest.mark.parametrize("damage", ["truncated", "random", "empty", "no_learner", "half_learner", "no_policy",
                                    "damaged_policy"])
def test_a_damaged_checkpoint_is_named_with_the_reason_and_never_with_torch_advice(tmp_path, damage):
    learner = Learner(small_policy(), CONFIG, "cpu")
    path = save_checkpoint(tmp_path, learner)
    data = path.read_bytes()
    if damage == "truncated":
        path.write_bytes(data[: len(data) // 2])
    elif damage == "random":
        path.write_bytes(np.random.default_rng(0).bytes(len(data)))
    elif damage == "empty":
        path.write_bytes(b"")
    elif damage == "no_learner":
        torch.save({"format": 1, "extra": {}}, path)
    else:
        payload = torch.load(path, weights_only=True)
        if damage == "half_learner":
            del payload["learner"]["optimizer"]["state"]
        elif damage == "no_policy":
            del payload["policy"]
        else:
            payload["policy"] = payload["policy"][: len(payload["policy"]) // 2]
        torch.save(payload, path)
    fresh = Learner(small_policy(), CONFIG, "cpu")
    before = {name: value.clone() for name, value in fresh.policy.state_dict().items()}
    with pytest.raises(CheckpointReadError) as refused:
        load_checkpoint(path, fresh)
    message = str(refused.value)
    assert message.startswith(f"{path}: ") and "\n" not in message, message
    assert "weights_only" not in message and "KeyError: " not in message, message
    assert all(torch.equal(before[name], value) for name, value in fresh.policy.state_dict().items())


def test_a_checkpoint_holds_the_policy_as_policy_bytes_and_one_of_format_1_still_resumes(tmp_path):
    learner = Learner(small_policy(seed=0), CONFIG, "cpu", seed=7)
    learner.update(batch(1))
    path = save_checkpoint(tmp_path, learner)
    payload = torch.load(path, weights_only=True)
    assert payload["format"] == 2 and "policy" not in payload["learner"] and "policy_config" not in payload
    # the bytes the weight broadcast and route workers use, kept as a uint8 tensor (stored raw)
    carried = policy_from_bytes(payload["policy"].numpy().tobytes())
    assert carried.version == learner.update_count and carried.policy == to_dict(learner.policy.config)
    for name, tensor in learner.policy.state_dict().items():
        assert np.array_equal(carried.arrays[name], tensor.numpy()), name
    # format 1, as checkpoints were written before: the weights in the learner state, the settings apart
    old = {**{key: value for key, value in payload.items() if key != "policy"}, "format": 1,
           "learner": {**payload["learner"], "policy": learner.policy.state_dict()},
           "policy_config": to_dict(learner.policy.config)}
    torch.save(old, path)
    resumed = Learner(small_policy(seed=99), CONFIG, "cpu", seed=123)
    load_checkpoint(path, resumed)
    for name, tensor in learner.policy.state_dict().items():
        assert torch.equal(resumed.policy.state_dict()[name], tensor), name


def test_other_ppo_settings_are_refused_on_resume(tmp_path):
    save_checkpoint(tmp_path, Learner(small_policy(), CONFIG, "cpu"))
    other = Learner(small_policy(), PpoConfig(epochs=4), "cpu")
    with pytest.raises(ValueError, match="other PPO settings"):
        load_checkpoint(latest_checkpoint(tmp_path), other)


def test_an_exported_policy_acts_the_same_is_smaller_and_cannot_resume(tmp_path):
    from common.ppo.checkpoint import export_policy, load_policy
    from services import export

    learner = Learner(small_policy(seed=0), CONFIG, "cpu", seed=7)
    learner.update(batch(1))
    saved = save_checkpoint(tmp_path / "run", learner, extra={"train_config": {"env_id": "toy"}})
    assert export.main([str(saved), str(tmp_path / "policy.pt"), "--note", "one update"]) == 0
    exported = tmp_path / "policy.pt"
    assert exported.stat().st_size < 0.6 * saved.stat().st_size
    spaces = OBSERVATIONS, ACTIONS
    original, shared = load_policy(saved, *spaces), load_policy(exported, *spaces)
    for name, value in original.state_dict().items():
        torch.testing.assert_close(shared.state_dict()[name], value, rtol=0, atol=0)
    payload = torch.load(exported, weights_only=True)
    assert payload["extra"]["note"] == "one update" and payload["extra"]["train_config"] == {"env_id": "toy"}
    assert payload["extra"]["exported_from"] == str(saved)
    with pytest.raises(ValueError, match="exported policy"):
        load_checkpoint(exported, Learner(small_policy(seed=1), CONFIG, "cpu", seed=7))
    assert export.main([str(tmp_path / "missing.pt"), str(tmp_path / "x.pt")]) == 2
    assert export_policy(saved, tmp_path / "again.pt").exists()


def test_a_driver_names_a_corrupt_checkpoint_and_why(tmp_path):
    from services.drivers import DriverError, read_checkpoint

    path = tmp_path / "model.pt"
    path.write_bytes(np.random.default_rng(29).bytes(4096))
    with pytest.raises(DriverError) as refused:
        read_checkpoint(path)
    assert str(refused.value) == (f"cannot read checkpoint {path}: it is not a torch checkpoint file, or it is "
                                  "damaged (cut short or overwritten)"), refused.value


def test_the_shipped_model_reads_the_same_once_exported_as_policy_bytes(tmp_path):
    from common.ppo.checkpoint import export_policy, read_payload

    model = Path(__file__).parents[2] / "models" / "planrl-compact.pt"
    if not model.is_file():
        pytest.skip("models/planrl-compact.pt is not in this checkout")
    _, shipped = read_payload(model)  # format 1
    exported = export_policy(model, tmp_path / "again.pt")
    _, again = read_payload(exported)
    assert torch.load(exported, weights_only=True)["format"] == 2
    # the policy bytes are stored raw: no larger than the format-1 file of the same weights
    assert exported.stat().st_size < 1.02 * model.stat().st_size
    assert again["policy_config"] == shipped["policy_config"] and again["preset"] == shipped["preset"]
    assert again["learner"]["policy"].keys() == shipped["learner"]["policy"].keys()
    for name, tensor in shipped["learner"]["policy"].items():
        assert torch.equal(again["learner"]["policy"][name], tensor) and again["learner"]["policy"][name].dtype == \
            tensor.dtype, name
