"""Driving data sets recorded by ``planrl collect``: HDF5 episode files, their index, a torch Dataset."""

from common.data.dataset import DrivingDataset
from common.data.index import CollectionError, merge_indexes, read_index

__all__ = ["CollectionError", "DrivingDataset", "merge_indexes", "read_index"]
