"""Every wire message survives a round trip; every kind of bad payload is refused with WireError."""

from __future__ import annotations

import dataclasses

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from common.wire import codec
from common.wire.codec import DecodeLimits, Rejections, decode, encode
from common.wire.schema import (
    ENVELOPE_VERSION,
    CheckpointAnnouncement,
    EvaluationResult,
    Heartbeat,
    Rollout,
    Weights,
    WireError,
)

T = 8


def assert_rollouts_equal(a: Rollout, b: Rollout) -> None:
    for field in dataclasses.fields(Rollout):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y), field.name
        elif isinstance(x, dict):
            assert x.keys() == y.keys(), field.name
            for key in x:
                assert np.asarray(x[key]).dtype == np.asarray(y[key]).dtype, (field.name, key)
                assert np.array_equal(x[key], y[key]), (field.name, key)
        else:
            assert x == y, field.name


def test_rollout_round_trip_is_exact_and_compresses_the_bev(make_rollout):
    rollout = make_rollout()
    payload = encode(rollout)
    back = decode(payload, Rollout)
    assert_rollouts_equal(rollout, back)
    raw = rollout.observations["bev"].nbytes
    assert len(payload) < raw / 50, f"{len(payload)} bytes for a {raw} byte BEV: observations not compressed"
    assert back.observations["bev"].flags.writeable


def test_weights_round_trip_keeps_names_dtypes_and_shapes():
    arrays = {
        "trunk.0.weight": np.arange(24, dtype=np.float32).reshape(2, 3, 4),
        "head.bias": np.array([0.5, -1.5], np.float16),
        "norm.num_batches_tracked": np.array(7, np.int64),
    }
    back = decode(encode(Weights(version=5, arrays=arrays, policy={"mlp_hidden": [64, 64]}, env_steps=1234)), Weights)
    assert back.version == 5 and back.env_steps == 1234 and back.policy == {"mlp_hidden": [64, 64]}
    assert list(back.arrays) == list(arrays)
    for name, array in arrays.items():
        assert back.arrays[name].dtype == array.dtype and back.arrays[name].shape == array.shape
        assert np.array_equal(back.arrays[name], array)


@pytest.mark.parametrize(
    "message",
    [
        CheckpointAnnouncement(step=40960, version=10, path="/ckpt/step_40960.pt", created=1.7e9),
        EvaluationResult(
            step=40960,
            version=10,
            checkpoint="/ckpt/step_40960.pt",
            suite="toy",
            metrics={"driving_score": 71.5, "route_completion": 88.0},
            routes=({"route": "r0", "driving_score": 71.5, "collisions": 1},),
            evaluated_at=1.7e9,
        ),
        Heartbeat(service="learner", instance="learner", time=1.7e9, status={"version": 3, "phase": "update"}),
    ],
)
def test_plain_messages_round_trip(message):
    assert decode(encode(message), type(message)) == message


def test_a_rollout_the_wire_refuses_is_refused_on_arrival(make_rollout):
    with pytest.raises(WireError, match="NaN"):
        decode(encode(make_rollout(rewards=np.full(T, np.nan, np.float32))), Rollout)
    with pytest.raises(WireError, match=r"\[0, 1\]"):
        decode(encode(make_rollout(unit_actions=np.full((T, 2), 1.5, np.float32))), Rollout)


def test_wrong_envelope_version_is_refused(make_rollout):
    envelope = msgpack.unpackb(encode(make_rollout()))
    envelope["schema"] = ENVELOPE_VERSION + 1
    with pytest.raises(WireError, match="schema version"):
        decode(msgpack.packb(envelope), Rollout)


def test_an_envelope_from_before_per_kind_versions_is_refused_by_its_version(make_rollout):
    envelope = msgpack.unpackb(encode(make_rollout()))
    old = {"schema": 1, "kind": "rollout", "body": envelope["body"]}
    with pytest.raises(WireError, match=f"schema version 1, this build reads {ENVELOPE_VERSION}"):
        decode(msgpack.packb(old), Rollout)


def test_another_version_of_a_kind_is_refused_naming_both_versions(make_rollout):
    messages = [
        make_rollout(),
        Weights(version=1, arrays={"w": np.zeros(2, np.float32)}, policy={"head_hidden": 8}),
        CheckpointAnnouncement(step=1, version=1, path="/ckpt/a.pt", created=1.7e9),
        Heartbeat(service="actor", instance="actor-0", time=1.7e9),
    ]
    for message in messages:
        envelope = msgpack.unpackb(encode(message))
        assert envelope["version"] == message.VERSION
        envelope["version"] = message.VERSION + 1
        kind = envelope["kind"]
        expected = f"{kind} version {message.VERSION + 1}, this build reads {kind} version {message.VERSION}"
        with pytest.raises(WireError, match=expected):
            decode(msgpack.packb(envelope), type(message))


def test_wrong_kind_is_refused(make_rollout):
    with pytest.raises(WireError, match="kind 'rollout', expected 'weights'"):
        decode(encode(make_rollout()), Weights)


def test_every_truncation_is_refused(make_rollout):
    payload = encode(make_rollout(steps=2))
    for cut in range(0, len(payload), max(1, len(payload) // 300)):
        with pytest.raises(WireError):
            decode(payload[:cut], Rollout)
    with pytest.raises(WireError, match="msgpack"):
        decode(payload + b"\x00", Rollout)


def test_oversized_message_and_array_are_refused_before_decoding(make_rollout):
    payload = encode(make_rollout())
    with pytest.raises(WireError, match="message limit"):
        decode(payload, Rollout, DecodeLimits(max_message_bytes=len(payload) - 1))
    with pytest.raises(WireError, match="byte limit"):
        decode(payload, Rollout, DecodeLimits(max_array_bytes=1024))


def _tamper(payload: bytes, edit) -> bytes:
    envelope = msgpack.unpackb(payload)
    edit(envelope["body"])
    return msgpack.packb(envelope)


@pytest.mark.parametrize(
    ("edit", "reason"),
    [
        (lambda b: b["rewards"].update(data=np.array([np.nan] * T, np.float32).tobytes()), "NaN"),
        (lambda b: b["values"].update(shape=[T - 1]), "bytes for shape"),
        (lambda b: b["log_probs"].update(shape=[T // 2, 2], data=b"\0" * 4 * T), r"shape \(8,\)"),
        (lambda b: b["unit_actions"].update(dtype="object"), "not allowed"),
        (lambda b: b["observations"]["bev"].update(data=b"not zstd at all"), "zstd"),
        (lambda b: b["observations"]["bev"].update(shape=[T, 15, 192, 191]), "zstd|bytes"),
        (lambda b: b.pop("sequence"), "missing"),
        (lambda b: b.update(extra=1), "unknown"),
        (lambda b: b.update(policy_version=-1), "policy_version"),
        (lambda b: b.update(actor_id=7), "actor_id"),
        (lambda b: b.update(bootstrap_value=float("inf")), "bootstrap_value"),
        (lambda b: b["events"].update(data=np.full(T, 9, np.int8).tobytes()), "events"),
        (lambda b: b["unit_actions"].update(data=np.full((T, 2), 1.5, np.float32).tobytes()), r"\[0, 1\]"),
    ],
)
def test_inconsistent_rollouts_are_refused_with_the_reason(edit, reason, make_rollout):
    with pytest.raises(WireError, match=reason):
        decode(_tamper(encode(make_rollout()), edit), Rollout)


def test_nan_weights_are_refused():
    arrays = {"w": np.array([1.0, np.nan], np.float32)}
    payload = msgpack.packb(
        {"schema": ENVELOPE_VERSION, "kind": "weights", "version": Weights.VERSION,
         "body": {"version": 1, "env_steps": 0, "arrays": {"w": codec.pack_array(arrays["w"])}, "policy": {"a": 1}}}
    )
    with pytest.raises(WireError, match="NaN"):
        decode(payload, Weights)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=512))
def test_random_bytes_raise_only_wire_errors(payload):
    for kind in (Rollout, Weights, CheckpointAnnouncement, EvaluationResult, Heartbeat):
        with pytest.raises(WireError):
            decode(payload, kind)


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_flipped_bytes_never_escape_as_other_errors(make_rollout, data):
    payload = bytearray(encode(make_rollout(steps=2)))
    for _ in range(data.draw(st.integers(1, 4))):
        index = data.draw(st.integers(0, len(payload) - 1))
        payload[index] = data.draw(st.integers(0, 255))
    try:
        decode(bytes(payload), Rollout)
    except WireError:
        pass


def test_rejections_count_per_source():
    rejections = Rejections()
    rejections.record("actor-1", WireError("bad"))
    rejections.record("actor-1", WireError("bad"))
    rejections.record("actor-2", WireError("bad"))
    assert rejections.counts == {"actor-1": 2, "actor-2": 1} and rejections.total == 3
