"""A policy as bytes, one format wherever a policy's weights leave a process or go into a file.

``policy_to_bytes`` makes them and ``policy_from_bytes`` reads them back: the learner's weight broadcast and
the actors that load it, the policies handed to route workers, training checkpoints and exported policies
(a torch file holding these bytes beside the optimiser's state) all use this pair. The bytes are the wire's
``Weights`` message: the policy's settings and its state_dict as named arrays with dtype and shape, encoded
by the codec (msgpack, no pickle), so whatever reads them is safe from a hostile or damaged source.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from common.config import to_dict
from common.wire.codec import DEFAULT_LIMITS, DecodeLimits, decode, encode
from common.wire.schema import Weights


def policy_to_bytes(state_dict: Mapping[str, torch.Tensor], settings: Any, version: int = 0,
                    env_steps: int = 0) -> bytes:
    """The bytes of a policy: ``state_dict`` (copied to CPU numpy, dtypes kept) and its ``settings`` (a
    ``PolicyConfig`` or the table of one), at ``version`` after ``env_steps`` env steps."""
    table = to_dict(settings) if dataclasses.is_dataclass(settings) else dict(settings)
    arrays = {name: tensor.detach().cpu().numpy() for name, tensor in state_dict.items()}
    return encode(Weights(version=version, arrays=arrays, policy=table, env_steps=env_steps))


def policy_from_bytes(data: bytes, limits: DecodeLimits = DEFAULT_LIMITS) -> Weights:
    """The policy in ``data`` (settings, arrays, version), or WireError saying why it is not one."""
    return decode(data, Weights, limits)


def state_dict_from_weights(weights: Weights) -> dict[str, torch.Tensor]:
    """The state_dict to ``load_state_dict`` (strict loading then catches a name or shape mismatch)."""
    return {name: torch.from_numpy(np.ascontiguousarray(array)) for name, array in weights.arrays.items()}


def fitting_state_dict(weights: Weights, own: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The weights as a state_dict for a module whose own is ``own``, or ValueError naming the first tensor
    that does not fit (name, shape, or a float where the module holds integers). Checked whole before any
    tensor is copied: torch's ``load_state_dict`` copies every tensor that fits before it raises, which
    would leave a module half overwritten under the old version's tag."""
    state = state_dict_from_weights(weights)
    missing, unknown = sorted(set(own) - set(state)), sorted(set(state) - set(own))
    if missing or unknown:
        raise ValueError(f"weights of version {weights.version} are of another network (missing {missing[:3]}, "
                         f"unknown {unknown[:3]})")
    for name, tensor in own.items():
        theirs = state[name]
        if tuple(theirs.shape) != tuple(tensor.shape):
            raise ValueError(f"weights of version {weights.version}: {name} has shape {tuple(theirs.shape)}, "
                             f"this network's {tuple(tensor.shape)}")
        if theirs.is_floating_point() != tensor.is_floating_point():
            raise ValueError(f"weights of version {weights.version}: {name} is {theirs.dtype}, this network's "
                             f"{tensor.dtype}")
    return state
