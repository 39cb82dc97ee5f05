"""One definition of a rollout for PPO and the wire: PPO's Segment is the wire's Rollout, the codec sends
every field of it, and a rollout is checked once, when it comes off the wire."""

from __future__ import annotations

import dataclasses

import msgpack
import numpy as np
import pytest

from common.ppo.segment import Segment
from common.wire import codec
from common.wire.codec import decode, decode_rollout, encode
from common.wire.rollout import RolloutBounds, check_rollout
from common.wire.schema import Rollout, WireError

BOUNDS = RolloutBounds({"bev": ((15, 192, 192), "uint8"), "measurements": ((6,), "float32")}, action_dim=2,
                       max_steps=128, max_abs_reward=1000.0, max_abs_value=1e6, max_abs_log_prob=1e6,
                       max_abs_episode_return=1e9)


def test_a_rollout_is_immutable(make_rollout):
    rollout = make_rollout()
    with pytest.raises(dataclasses.FrozenInstanceError):
        rollout.policy_version = 4
    with pytest.raises(dataclasses.FrozenInstanceError):
        rollout.rewards = np.zeros(8, np.float32)


def test_a_segment_is_the_rollout_and_comes_back_equal(make_rollout):
    assert Segment is Rollout
    segment = make_rollout()
    back = decode_rollout(encode(segment), BOUNDS)
    for field in dataclasses.fields(Segment):
        x, y = getattr(segment, field.name), getattr(back, field.name)
        if field.name == "observations":
            assert x.keys() == y.keys()
            assert all(np.array_equal(x[key], y[key]) and x[key].dtype == y[key].dtype for key in x)
        elif isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y), field.name
        else:
            assert x == y and type(x) is type(y), field.name


@pytest.mark.parametrize("name", [field.name for field in dataclasses.fields(Rollout)])
def test_every_field_of_the_definition_travels_and_is_required(make_rollout, name):
    envelope = msgpack.unpackb(encode(make_rollout()))
    assert set(envelope["body"]) == {field.name for field in dataclasses.fields(Rollout)}
    del envelope["body"][name]
    with pytest.raises(WireError, match=f"missing \\['{name}'\\]"):
        decode(msgpack.packb(envelope), Rollout)


def test_a_rollout_is_checked_when_it_comes_off_the_wire_not_when_built(make_rollout, monkeypatch):
    checked = []
    monkeypatch.setattr(codec, "check_rollout", lambda rollout, bounds=None: checked.append(bounds)
                        or check_rollout(rollout, bounds))
    broken = make_rollout(values=np.full(8, np.inf, np.float32))  # built and sent unchecked, as an actor does
    payload = encode(broken)
    assert checked == []
    with pytest.raises(WireError, match="values: contains NaN or infinity"):
        decode_rollout(payload, BOUNDS)
    assert checked == [BOUNDS]  # once, with the receiver's bounds in the same pass


def test_a_step_both_terminated_and_truncated_is_refused(make_rollout):
    with pytest.raises(WireError, match="both terminated and truncated"):
        decode(encode(make_rollout(truncated=np.ones(8, bool))), Rollout)


def test_the_receivers_bounds_refuse_what_the_invariants_allow(make_rollout):
    rollout = make_rollout()
    with pytest.raises(WireError, match="measurements"):
        decode_rollout(encode(rollout), dataclasses.replace(BOUNDS, observations={**BOUNDS.observations,
                                                                                  "measurements": ((7,), "float32")}))
    with pytest.raises(WireError, match="dimensions"):
        decode_rollout(encode(rollout), dataclasses.replace(BOUNDS, action_dim=3))
    with pytest.raises(WireError, match="more than the segment length 4"):
        decode_rollout(encode(rollout), dataclasses.replace(BOUNDS, max_steps=4))
    with pytest.raises(WireError, match="bootstrap_value"):
        decode_rollout(encode(make_rollout(bootstrap_value=2e6)), BOUNDS)


def test_numbers_are_plain_python_ones(make_rollout):
    rollout = make_rollout(bootstrap_value=np.float32(0.5), sequence=np.int64(3), event_counts={"collision": np.int64(2)})
    back = decode(encode(rollout), Rollout)
    assert type(back.bootstrap_value) is float and type(back.sequence) is int
    assert type(back.event_counts["collision"]) is int
