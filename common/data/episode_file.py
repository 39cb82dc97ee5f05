"""One driven route or episode as one HDF5 file: per-step arrays, and the episode's facts as attributes.

Row t of every per-step dataset describes the same moment: the observation at step t, the action chosen
from it, and what stepping with that action did (the trajectory planned, the control sent, the reward,
the progress and the event after the step).

| dataset          | shape / dtype        | content                                                        |
|------------------|----------------------|----------------------------------------------------------------|
| bev              | (N, 15, H, W) uint8  | the BEV observation                                            |
| measurements     | (N, 6) float32       | [steer, throttle, brake, gear, v_lon, v_lat]                   |
| action           | (N, 2) float32       | plan mode [a_lon m/s², a_lat m]; control mode [accel, steer]   |
| trajectory       | (N, K, 4) float32    | planned [x, y, yaw, v] in the ego frame of step t (x forward,  |
|                  |                      | y left) at the times of attribute ``trajectory_times``; K = 0  |
|                  |                      | in control mode                                                |
| control          | (N, 3) float32       | [throttle, steer, brake] sent to the vehicle                   |
| ego_pose         | (N, 3) float32       | [x, y, yaw] of the ego in the town's frame at step t           |
| speed            | (N,) float32         | ego speed at step t [m/s]                                      |
| reward           | (N,) float32         | the env's reward for the step                                  |
| route_progress   | (N,) float32         | fraction of the route driven after the step                    |
| event            | (N,) utf-8 string    | the event that ended the episode on this step, else ""         |
| value            | (N,) float32         | learned policies only: the value head's output                 |
| beta_alpha/_beta | (N, 2) float32       | learned policies only: the Beta distribution's α, β            |
| features         | (N, 256) float32     | learned policies only: the encoder output the heads read       |

Attributes: ``town``, ``route_id`` (suites), ``seed`` (the reset seed, and the torch seed of sampled actions;
a suite's route fixes its own traffic), ``action_mode``, ``trajectory_times``, ``policy`` (checkpoint path
or "scripted"), ``policy_run_config`` (the checkpoint's run settings), ``preset`` and ``bev`` (the preset
whose BEV was recorded, "" for a checkpoint that names none, and the whole BevConfig: size, resolution,
ego row, line widths), ``planrl_version``, ``sampled``,
``record`` (steps, return, ending event, infractions; with a suite the leaderboard ``route_record``), and
``steps``, ``format``. They hold plain values or JSON text (names ending in ``_json``); ``read_attributes``
decodes both.
Files are written under a temporary name, flushed to disk and renamed, so a file that exists is whole.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import h5py
import numpy as np

FORMAT_VERSION = 1
STEP_FIELDS: dict[str, np.dtype] = {
    "bev": np.dtype(np.uint8),
    "measurements": np.dtype(np.float32),
    "action": np.dtype(np.float32),
    "trajectory": np.dtype(np.float32),
    "control": np.dtype(np.float32),
    "ego_pose": np.dtype(np.float32),
    "speed": np.dtype(np.float32),
    "reward": np.dtype(np.float32),
    "route_progress": np.dtype(np.float32),
    "event": h5py.string_dtype("utf-8"),
}
POLICY_FIELDS: dict[str, np.dtype] = {
    "value": np.dtype(np.float32),
    "beta_alpha": np.dtype(np.float32),
    "beta_beta": np.dtype(np.float32),
    "features": np.dtype(np.float32),
}
_FLUSH_EVERY = 32
"""Steps buffered in memory before they go to the file (a long route would not fit in memory)."""
_COMPRESSION = {"compression": "gzip", "compression_opts": 4}
"""The BEV is mostly empty: ~3.4 KB a frame at level 4 against 5.4 at level 1 and 12 with lzf, for ~7 ms
a frame of writing (the env takes ~50 ms a step); reading is ~3 ms a frame at any level."""


class EpisodeWriter:
    """``append(step)`` per step, then ``finish(attributes)``; ``discard()`` (or an exception inside the
    ``with`` block) leaves nothing behind."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        handle, temporary = tempfile.mkstemp(prefix=f".{self.path.stem}_", suffix=".tmp", dir=self.path.parent)
        os.close(handle)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)  # mkstemp's 0600 would hide the data from other users
        self._temporary = Path(temporary)
        self._file: h5py.File | None = h5py.File(self._temporary, "w")
        self._buffer: dict[str, list] = {}
        self.steps = 0

    def append(self, step: dict[str, Any]) -> None:
        if not self._buffer:
            unknown = set(step) - set(STEP_FIELDS) - set(POLICY_FIELDS)
            if unknown:
                raise ValueError(f"unknown step fields {sorted(unknown)}")
            self._buffer = {name: [] for name in step}
        if set(step) != set(self._buffer):
            raise ValueError(f"step fields changed: {sorted(step)} after {sorted(self._buffer)}")
        for name, value in step.items():
            self._buffer[name].append(value)
        self.steps += 1
        if len(self._buffer[next(iter(self._buffer))]) >= _FLUSH_EVERY:
            self._flush()

    def _flush(self) -> None:
        assert self._file is not None
        for name, values in self._buffer.items():
            if not values:
                continue
            dtype = STEP_FIELDS.get(name, POLICY_FIELDS.get(name))
            block = np.array(values, dtype=object if name == "event" else dtype)
            if name not in self._file:
                row = block.shape[1:]
                # one step per chunk: a reader picking random steps decompresses only what it reads
                chunks = (1, *row) if row and int(np.prod(row)) > 0 else None
                self._file.create_dataset(name, shape=(0, *row), maxshape=(None, *row), dtype=dtype,
                                          chunks=chunks or True, **_COMPRESSION)
            dataset = self._file[name]
            start = dataset.shape[0]
            dataset.resize(start + len(block), axis=0)
            dataset[start:] = block
            values.clear()

    def finish(self, attributes: dict[str, Any]) -> Path:
        """Write the attributes, close, flush to disk and rename to the final name."""
        assert self._file is not None, "finish() after finish() or discard()"
        self._flush()
        attrs = self._file.attrs
        attrs["format"] = FORMAT_VERSION
        attrs["steps"] = self.steps
        for name, value in attributes.items():
            if isinstance(value, (dict, list, tuple)) or value is None:
                attrs[f"{name}_json"] = json.dumps(value, default=str)
            else:
                attrs[name] = value
        self._file.close()
        self._file = None
        with open(self._temporary, "rb+") as stream:
            os.fsync(stream.fileno())
        os.replace(self._temporary, self.path)
        directory = os.open(self.path.parent, os.O_RDONLY)
        try:
            os.fsync(directory)
        finally:
            os.close(directory)
        return self.path

    def discard(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
        self._temporary.unlink(missing_ok=True)

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, kind, error, trace) -> None:
        if kind is not None or self._file is not None:
            self.discard()


def read_attributes(file: h5py.File) -> dict[str, Any]:
    """The file's attributes as Python values, JSON ones decoded (``route_record_json`` -> ``route_record``)."""
    values: dict[str, Any] = {}
    for name, value in file.attrs.items():
        if name.endswith("_json"):
            values[name.removesuffix("_json")] = json.loads(value)
        elif isinstance(value, np.generic):
            values[name] = value.item()
        elif isinstance(value, bytes):
            values[name] = value.decode()
        else:
            values[name] = value
    return values


def ego_frame(trajectory: np.ndarray, x: float, y: float, yaw: float) -> np.ndarray:
    """(K, 4) world-frame [x, y, yaw, v] as seen from a pose: x forward, y left, yaw relative, v as is."""
    cos, sin = np.cos(yaw), np.sin(yaw)
    dx, dy = trajectory[:, 0] - x, trajectory[:, 1] - y
    relative_yaw = np.mod(trajectory[:, 2] - yaw + np.pi, 2 * np.pi) - np.pi
    return np.stack([cos * dx + sin * dy, -sin * dx + cos * dy, relative_yaw, trajectory[:, 3]],
                    axis=1).astype(np.float32)
