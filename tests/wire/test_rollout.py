"""The wire's Rollout is its own frozen message: PPO's Segment converts to and from it at the services'
boundary, and a change to Segment cannot change what travels."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from common.ppo.segment import Segment
from common.wire.codec import decode, encode
from common.wire.schema import Rollout, WireError


def segment_of(rollout: Rollout) -> Segment:
    return Segment(**rollout.to_dict())


def test_a_rollout_is_immutable(make_rollout):
    rollout = make_rollout()
    with pytest.raises(dataclasses.FrozenInstanceError):
        rollout.policy_version = 4
    with pytest.raises(dataclasses.FrozenInstanceError):
        rollout.rewards = np.zeros(8, np.float32)


def test_a_segment_travels_as_a_rollout_and_comes_back_equal(make_rollout):
    segment = segment_of(make_rollout())
    back = segment_of(decode(encode(Rollout.of(segment)), Rollout))
    for field in dataclasses.fields(Segment):
        x, y = getattr(segment, field.name), getattr(back, field.name)
        if field.name == "observations":
            assert x.keys() == y.keys()
            assert all(np.array_equal(x[key], y[key]) and x[key].dtype == y[key].dtype for key in x)
        elif isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y), field.name
        else:
            assert x == y and type(x) is type(y), field.name


def test_a_field_added_to_segment_does_not_change_the_wire(make_rollout):
    segment = segment_of(make_rollout())
    Extended = dataclasses.make_dataclass("Extended", [("advantage_hint", float, dataclasses.field(default=1.0))],
                                          bases=(Segment,))
    extended = Extended(**vars(segment))
    assert encode(Rollout.of(extended)) == encode(Rollout.of(segment))


def test_a_field_missing_from_the_source_fails_loudly(make_rollout):
    fields = make_rollout().to_dict()
    del fields["truncation_values"]
    Shrunk = dataclasses.make_dataclass("Shrunk", list(fields))
    with pytest.raises(TypeError, match="truncation_values"):
        Rollout.of(Shrunk(**fields))


def test_a_rollout_validates_what_it_is_built_from(make_rollout):
    segment = segment_of(make_rollout())
    segment.values = np.full(8, np.inf, np.float32)  # Segment is PPO's mutable record; the wire's is checked
    with pytest.raises(WireError, match="values: contains NaN or infinity"):
        Rollout.of(segment)


def test_numbers_are_plain_python_ones(make_rollout):
    rollout = make_rollout(bootstrap_value=np.float32(0.5), sequence=np.int64(3), event_counts={"collision": np.int64(2)})
    assert type(rollout.bootstrap_value) is float and type(rollout.sequence) is int
    assert type(rollout.event_counts["collision"]) is int
