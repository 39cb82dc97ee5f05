"""The checks every wire message is made of: each raises ``WireError`` naming the field and what is wrong."""

from __future__ import annotations

import math

import numpy as np

WIRE_DTYPES = frozenset(
    {"bool", "uint8", "int8", "int16", "int32", "int64", "uint16", "uint32", "float16", "float32", "float64"}
)
"""Array dtypes allowed on the wire; anything else (object, strings, structured) is refused."""


class WireError(ValueError):
    """A message is malformed, truncated, oversized, of another version, or inconsistent."""


def check_array(name: str, value: object, *, finite: bool = True) -> np.ndarray:
    if not isinstance(value, np.ndarray):
        raise WireError(f"{name}: expected a numpy array, got {type(value).__name__}")
    if value.dtype.name not in WIRE_DTYPES:
        raise WireError(f"{name}: dtype {value.dtype} is not allowed on the wire")
    if finite and value.dtype.kind == "f" and not np.isfinite(value).all():
        raise WireError(f"{name}: contains NaN or infinity")
    return value


def check_dtype(name: str, value: np.ndarray, kinds: str) -> None:
    if value.dtype.kind not in kinds:
        raise WireError(f"{name}: dtype {value.dtype} is not of kind {kinds!r}")


def check_int(name: str, value: object, minimum: int = 0) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise WireError(f"{name}: expected an integer >= {minimum}, got {value!r}")


def check_finite(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise WireError(f"{name}: expected a number, got {value!r}")
    if not math.isfinite(float(value)):
        raise WireError(f"{name}: {value!r} is not finite")


def check_text(name: str, value: object) -> None:
    if not isinstance(value, str) or not value:
        raise WireError(f"{name}: expected a non-empty string, got {value!r}")
