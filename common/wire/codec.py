"""msgpack encoding of the schema's messages: arrays as raw bytes with dtype and shape, no pickle.

The envelope is ``{"schema": ENVELOPE_VERSION, "kind": <name>, "version": <the kind's VERSION>, "body":
{...}}``; the envelope format's version keeps the key "schema" it had before kinds had their own, so an
older build refuses these messages by their version too. Decoding is strict: any malformed, truncated,
oversized or other-version payload, an array whose bytes do not match its dtype and shape, a NaN, or an
inconsistent shape raises ``WireError`` with the reason, and nothing else escapes. Services catch it,
count it in ``Rejections`` and carry on.

Observation arrays (the 15x192x192 BEV) are compressed with zstd level 1: ~0.13 ms and ~300x per frame on
this machine (../shared/notes/zenoh_torch.md §6).
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import math
import re
import threading
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

import msgpack
import numpy as np
import zstandard

from common.wire.schema import (
    ENVELOPE_VERSION,
    WIRE_DTYPES,
    CheckpointAnnouncement,
    EvaluationResult,
    Heartbeat,
    Message,
    Rollout,
    RouteClaim,
    RouteScore,
    Weights,
    WireError,
)
from common.wire.rollout import ARRAY_FIELDS, SCALAR_FIELDS, RolloutBounds, check_rollout
from common.wire.rollout import FIELDS as ROLLOUT_FIELDS

log = logging.getLogger(__name__)

M = TypeVar("M", bound=Message)


@dataclasses.dataclass(frozen=True)
class DecodeLimits:
    """Size bounds checked before any allocation, so a hostile or broken payload cannot exhaust memory."""

    max_message_bytes: int = 256 * 1024 * 1024
    """Largest encoded payload accepted [bytes]."""
    max_array_bytes: int = 512 * 1024 * 1024
    """Largest decoded (decompressed) array accepted [bytes]."""

    def __post_init__(self) -> None:
        if self.max_message_bytes <= 0 or self.max_array_bytes <= 0:
            raise ValueError("DecodeLimits: sizes must be positive")


DEFAULT_LIMITS = DecodeLimits()

_ZSTD_LEVEL = 1
# zstd contexts are not thread-safe and zenoh callbacks run on zenoh's threads: one pair per thread.
_zstd = threading.local()


def _compressor() -> zstandard.ZstdCompressor:
    if not hasattr(_zstd, "compressor"):
        _zstd.compressor = zstandard.ZstdCompressor(level=_ZSTD_LEVEL)
        _zstd.decompressor = zstandard.ZstdDecompressor()
    return _zstd.compressor


def _decompressor() -> zstandard.ZstdDecompressor:
    _compressor()
    return _zstd.decompressor


# ---------------------------------------------------------------------------------------------- arrays


def pack_array(array: np.ndarray, *, compress: bool = False) -> dict[str, Any]:
    """``{"dtype", "shape", "data"[, "zstd"]}`` of a numpy array (C order, native little-endian)."""
    array = np.asarray(array)
    if array.dtype.name not in WIRE_DTYPES:
        raise WireError(f"dtype {array.dtype} is not allowed on the wire")
    data = np.ascontiguousarray(array).astype(array.dtype.newbyteorder("<"), copy=False).tobytes()
    packed: dict[str, Any] = {"dtype": array.dtype.name, "shape": list(array.shape)}
    if compress:
        packed["data"] = _compressor().compress(data)
        packed["zstd"] = True
    else:
        packed["data"] = data
    return packed


def unpack_array(packed: object, name: str, limits: DecodeLimits = DEFAULT_LIMITS) -> np.ndarray:
    """Inverse of ``pack_array``; checks dtype, shape and byte count before building the array."""
    if not isinstance(packed, dict):
        raise WireError(f"{name}: expected an array record, got {type(packed).__name__}")
    unknown = set(packed) - {"dtype", "shape", "data", "zstd"}
    if unknown:
        raise WireError(f"{name}: unknown array fields {sorted(unknown)}")
    dtype_name, shape, data = packed.get("dtype"), packed.get("shape"), packed.get("data")
    if dtype_name not in WIRE_DTYPES:
        raise WireError(f"{name}: dtype {dtype_name!r} is not allowed on the wire")
    if not isinstance(shape, list) or not all(
        isinstance(n, int) and not isinstance(n, bool) and 0 <= n for n in shape
    ):
        raise WireError(f"{name}: bad shape {shape!r}")
    if not isinstance(data, bytes):
        raise WireError(f"{name}: data is not bytes")
    dtype = np.dtype(dtype_name).newbyteorder("<")
    expected = math.prod(shape) * dtype.itemsize
    if expected > limits.max_array_bytes:
        raise WireError(f"{name}: {expected} bytes exceeds the {limits.max_array_bytes} byte limit")
    compressed = packed.get("zstd", False)
    if compressed is True:
        try:
            data = _decompressor().decompress(data, max_output_size=expected)
        except zstandard.ZstdError as error:
            raise WireError(f"{name}: zstd: {error}") from None
    elif compressed is not False:
        raise WireError(f"{name}: zstd flag must be true or false")
    if len(data) != expected:
        raise WireError(f"{name}: {len(data)} bytes for shape {shape} of {dtype_name} (need {expected})")
    # frombuffer over bytes is read-only; copy so consumers (torch.from_numpy) may write.
    return np.frombuffer(data, dtype=dtype).astype(dtype.newbyteorder("="), copy=True).reshape(shape)


def _pack_arrays(arrays: Mapping[str, np.ndarray], *, compress: bool = False) -> dict[str, Any]:
    return {name: pack_array(array, compress=compress) for name, array in arrays.items()}


def _unpack_arrays(packed: object, name: str, limits: DecodeLimits) -> dict[str, np.ndarray]:
    if not isinstance(packed, dict):
        raise WireError(f"{name}: expected a map of arrays")
    return {key: unpack_array(value, f"{name}[{key}]", limits) for key, value in packed.items()}


# -------------------------------------------------------------------------------------------- messages

def _plain_scalar(name: str, value: Any) -> Any:
    """A rollout's scalar field as msgpack packs it (an actor's numbers may be numpy scalars)."""
    if name == "event_counts":
        return {str(event): int(count) for event, count in value.items()}
    if name == "bootstrap_value":
        return float(value)
    return value if isinstance(value, str) else int(value)


def _rollout_body(message: Rollout) -> dict[str, Any]:
    body: dict[str, Any] = {name: pack_array(getattr(message, name)) for name in ARRAY_FIELDS}
    body["observations"] = _pack_arrays(message.observations, compress=True)
    body.update({name: _plain_scalar(name, getattr(message, name)) for name in SCALAR_FIELDS})
    return body


def _rollout_from(body: dict[str, Any], limits: DecodeLimits, bounds: RolloutBounds | None = None) -> Rollout:
    _expect_fields(body, {field.name for field in ROLLOUT_FIELDS})
    fields: dict[str, Any] = {name: unpack_array(body[name], name, limits) for name in ARRAY_FIELDS}
    fields["observations"] = _unpack_arrays(body["observations"], "observations", limits)
    fields.update({name: body[name] for name in SCALAR_FIELDS})
    rollout = Rollout(**fields)
    check_rollout(rollout, bounds)
    # Plain Python numbers from here on (a forged message's bootstrap value may be an int).
    return dataclasses.replace(rollout, bootstrap_value=float(rollout.bootstrap_value))


def decode_rollout(payload: bytes, bounds: RolloutBounds, limits: DecodeLimits = DEFAULT_LIMITS) -> Rollout:
    """The rollout in ``payload`` if it is one and fits what the receiver expects (``bounds``); WireError
    saying why otherwise. Like ``decode(payload, Rollout)``, with the receiver's checks in the same pass."""
    return _built("rollout", lambda: _rollout_from(_open(payload, Rollout, limits), limits, bounds))


def _weights_body(message: Weights) -> dict[str, Any]:
    return {"version": int(message.version), "env_steps": int(message.env_steps), "arrays": _pack_arrays(message.arrays),
            "policy": dict(message.policy)}


def _weights_from(body: dict[str, Any], limits: DecodeLimits) -> Weights:
    _expect_fields(body, {"version", "env_steps", "arrays", "policy"})
    return Weights(body["version"], _unpack_arrays(body["arrays"], "arrays", limits), body["policy"], body["env_steps"])


def _plain_body(message: Any) -> dict[str, Any]:
    body = dataclasses.asdict(message)
    if isinstance(message, EvaluationResult):
        body["routes"] = [dict(record) for record in message.routes]
    return body


def _plain_from(cls: type) -> Callable[[dict[str, Any], DecodeLimits], Any]:
    names = {field.name for field in dataclasses.fields(cls)}

    def build(body: dict[str, Any], limits: DecodeLimits) -> Any:
        _expect_fields(body, names)
        if cls is EvaluationResult:
            if not isinstance(body["routes"], list):
                raise WireError("routes: expected a list")
            body = {**body, "routes": tuple(body["routes"])}
        try:
            return cls(**body)
        except TypeError as error:
            raise WireError(f"{cls.__name__}: {error}") from None

    return build


_KINDS: dict[str, tuple[type, Callable[[Any], dict[str, Any]], Callable[[dict[str, Any], DecodeLimits], Any]]] = {
    "rollout": (Rollout, _rollout_body, _rollout_from),
    "weights": (Weights, _weights_body, _weights_from),
    "checkpoint": (CheckpointAnnouncement, _plain_body, _plain_from(CheckpointAnnouncement)),
    "evaluation": (EvaluationResult, _plain_body, _plain_from(EvaluationResult)),
    "heartbeat": (Heartbeat, _plain_body, _plain_from(Heartbeat)),
    "route_claim": (RouteClaim, _plain_body, _plain_from(RouteClaim)),
    "route_score": (RouteScore, _plain_body, _plain_from(RouteScore)),
}
_KIND_OF = {cls: kind for kind, (cls, _, _) in _KINDS.items()}


def _expect_fields(body: dict[str, Any], names: set[str]) -> None:
    missing, unknown = names - set(body), set(body) - names
    if missing or unknown:
        raise WireError(f"fields missing {sorted(missing)} or unknown {sorted(unknown)}")


def encode(message: Message) -> bytes:
    """The msgpack envelope of ``message``."""
    kind = _KIND_OF.get(type(message))
    if kind is None:
        raise TypeError(f"not a wire message: {type(message).__name__}")
    envelope = {"schema": ENVELOPE_VERSION, "kind": kind, "version": message.VERSION, "body": _KINDS[kind][1](message)}
    return msgpack.packb(envelope, use_bin_type=True)


def decode(payload: bytes, expect: type[M], limits: DecodeLimits = DEFAULT_LIMITS) -> M:
    """The message of type ``expect`` in ``payload``; ``WireError`` saying why when it is not one."""
    kind = _KIND_OF[expect]
    return _built(kind, lambda: _KINDS[kind][2](_open(payload, expect, limits), limits))


def _built(kind: str, build: Callable[[], M]) -> M:
    """``build()``, with any error of a malformed body as a WireError (and nothing else escaping)."""
    try:
        return build()
    except WireError:
        raise
    except (TypeError, ValueError, OverflowError) as error:
        raise WireError(f"{kind}: {type(error).__name__}: {error}") from None


def _open(payload: bytes, expect: type[Message], limits: DecodeLimits) -> dict[str, Any]:
    """The body of the envelope in ``payload``, once its size, format, kind and version are checked."""
    if not isinstance(payload, (bytes, bytearray)):
        raise WireError(f"payload is {type(payload).__name__}, not bytes")
    if len(payload) > limits.max_message_bytes:
        raise WireError(f"{len(payload)} bytes exceeds the {limits.max_message_bytes} byte message limit")
    try:
        # unpackb bounds every length field by len(payload), so a lying header cannot allocate more.
        envelope = msgpack.unpackb(payload, raw=False, use_list=True, strict_map_key=True)
    except (msgpack.exceptions.ExtraData, msgpack.exceptions.UnpackException, ValueError, TypeError) as error:
        raise WireError(f"not a msgpack message: {type(error).__name__}: {error}") from None
    # The format version first: an envelope of another format may lack or misplace the other fields.
    if isinstance(envelope, dict) and "schema" in envelope and envelope["schema"] != ENVELOPE_VERSION:
        raise WireError(f"schema version {envelope['schema']!r}, this build reads {ENVELOPE_VERSION}")
    if not isinstance(envelope, dict) or set(envelope) != {"schema", "kind", "version", "body"}:
        raise WireError("not a PlanRL envelope (expected schema, kind, version, body)")
    kind = envelope["kind"]
    expected_kind = _KIND_OF[expect]
    if kind != expected_kind:
        raise WireError(f"kind {kind!r}, expected {expected_kind!r}")
    if envelope["version"] != expect.VERSION:
        raise WireError(f"{kind} version {envelope['version']!r}, this build reads {kind} version {expect.VERSION}")
    if not isinstance(envelope["body"], dict):
        raise WireError("body is not a map")
    return envelope["body"]


MAX_LOGGED_SOURCES = 10_000
"""Sources whose reasons are remembered (ids are the sender's to choose); later ones are only counted."""


class Rejections:
    """Counts every rejected message by source, and logs each distinct reason once per source (numbers in
    the reason do not make it distinct), so a later, different fault of a source is never hidden by an
    earlier one. At most ``max_reasons`` reasons are logged per source, then one line says so."""

    def __init__(self, max_reasons: int = 20) -> None:
        self.counts: collections.Counter[str] = collections.Counter()
        self.max_reasons = max_reasons
        self._reasons: dict[str, set[str]] = collections.defaultdict(set)
        self._lock = threading.Lock()

    def record(self, source: str, error: Exception) -> None:
        text = f"{type(error).__name__}: {error}"
        reason = re.sub(r"\d+(\.\d+)?", "#", text)
        with self._lock:
            self.counts[source] += 1
            count = self.counts[source]
            tracked = source in self._reasons or len(self._reasons) < MAX_LOGGED_SOURCES
            seen = self._reasons[source] if tracked else {reason}
            new = reason not in seen and len(seen) <= self.max_reasons
            if new:
                seen.add(reason)
            full = len(seen) > self.max_reasons
        if new and not full:
            log.warning("rejected message #%d from %s: %s", count, source, text)
        elif new:
            log.warning("rejected message #%d from %s: %s; further reasons from %s are counted, not logged",
                        count, source, text, source)

    @property
    def total(self) -> int:
        return sum(self.counts.values())
