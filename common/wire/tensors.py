"""Weights messages to and from torch state_dicts (the policy's weights travel as named numpy arrays)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

from common.wire.schema import Weights


def weights_from_state_dict(state_dict: Mapping[str, torch.Tensor], version: int, env_steps: int = 0) -> Weights:
    """A Weights message of ``state_dict`` (copied to CPU numpy, dtypes kept)."""
    return Weights(
        version=version,
        arrays={name: tensor.detach().cpu().numpy() for name, tensor in state_dict.items()},
        env_steps=env_steps,
    )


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
