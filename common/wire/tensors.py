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
