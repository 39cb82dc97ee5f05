"""A torch Dataset over a collection made by ``planrl collect``: every step of every finished file.

    from common.data import DrivingDataset
    data = DrivingDataset("data/lb_train", history=3, fields=("bev", "measurements", "action"))
    item = data[1234]          # {"bev": (4, 15, H, W) uint8, "measurements": (4, 6), "action": (2,), ...}

Steps are numbered across files in index order. With ``history=h`` the fields in ``HISTORY_FIELDS``
come as the h + 1 frames t-h .. t (oldest first); before the episode's first step its first frame is
repeated. Files are opened lazily, once per process, so the dataset works in DataLoader workers.
"""

from __future__ import annotations

import bisect
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from common.data.episode_file import read_attributes
from common.data.index import done_entries, index_path, read_index

HISTORY_FIELDS = ("bev", "measurements")


class DrivingDataset(Dataset):
    def __init__(self, collection: str | Path, history: int = 0, fields: Sequence[str] | None = None) -> None:
        if history < 0:
            raise ValueError(f"history must not be negative, got {history}")
        index = read_index(collection)
        folder = index_path(collection).parent
        self.settings: dict[str, Any] = index["settings"]
        self.entries = done_entries(index)
        self.paths = [folder / entry["file"] for entry in self.entries]
        self.history = history
        self.lengths: list[int] = []
        available: set[str] | None = None
        for path in self.paths:
            with h5py.File(path, "r") as file:
                self.lengths.append(int(file.attrs["steps"]))
                names = {name for name, item in file.items() if isinstance(item, h5py.Dataset)}
                available = names if available is None else available & names
        available = available or set()
        if fields is None:
            self.fields = tuple(sorted(available))
        else:
            missing = sorted(set(fields) - available)
            if missing:
                raise ValueError(f"fields {missing} are not in every file of {collection}; there are "
                                 f"{sorted(available)}")
            self.fields = tuple(fields)
        self.starts = np.concatenate([[0], np.cumsum(self.lengths)]).astype(np.int64)
        self._files: dict[int, h5py.File] = {}
        self._pid = os.getpid()

    def __len__(self) -> int:
        return int(self.starts[-1])

    def locate(self, index: int) -> tuple[int, int]:
        """(file number, step in that file) of dataset step ``index``."""
        if index < 0:
            index += len(self)
        if not 0 <= index < len(self):
            raise IndexError(f"step {index} is outside the dataset ({len(self)} steps)")
        number = bisect.bisect_right(self.starts, index) - 1
        return number, index - int(self.starts[number])

    def attributes(self, number: int) -> dict[str, Any]:
        """The attributes of file ``number``: town, route, seed, policy, route record, ..."""
        return read_attributes(self._file(number))

    def _file(self, number: int) -> h5py.File:
        if os.getpid() != self._pid:  # a forked DataLoader worker must not share the parent's handles
            self._files, self._pid = {}, os.getpid()
        if number not in self._files:
            self._files[number] = h5py.File(self.paths[number], "r")
        return self._files[number]

    def __getitem__(self, index: int) -> dict[str, Any]:
        number, step = self.locate(index)
        file = self._file(number)
        item: dict[str, Any] = {}
        for name in self.fields:
            dataset = file[name]
            if self.history and name in HISTORY_FIELDS:
                first = max(step - self.history, 0)
                frames = dataset[first:step + 1]
                if len(frames) < self.history + 1:
                    padding = np.repeat(frames[:1], self.history + 1 - len(frames), axis=0)
                    frames = np.concatenate([padding, frames])
                item[name] = torch.from_numpy(frames)
            elif name == "event":
                value = dataset[step]
                item[name] = value.decode() if isinstance(value, bytes) else str(value)
            else:
                item[name] = torch.from_numpy(np.asarray(dataset[step]))
        item["file_index"] = number
        item["step"] = step
        return item

    def close(self) -> None:
        for file in self._files.values():
            file.close()
        self._files = {}

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_files"] = {}
        return state
