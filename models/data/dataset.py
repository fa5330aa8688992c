"""The training dataset as a PyTorch ``Dataset``: :class:`models.data.storage.DatasetReader`'s samples as tensors.

The layout on disk, writing and the torch-free reading are in :mod:`models.data.storage`;
this module is what training adds on top, and the only part of ``models.data`` that imports torch.

One dataset holds one terrain; :class:`MultiTerrainDataset` trains on several (``noe train --data A
B C``), so that a terrain the policy never saw looks less new.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import torch
from torch.utils.data import Dataset

from terrains.elevation_map import ElevationMap
from terrains.errors import NoeError

from .storage import DatasetReader, collection_key


class NoeDataset(DatasetReader, Dataset):
    """Samples of a dataset directory as dicts of float32 tensors, read lazily from HDF5.

    Items are :meth:`DatasetReader.sample`'s arrays, shared with torch (no copy): images
    (3, H, W) in [0, 1], ``log_depth`` (1, H, W), the vectors as float32, and ``terrain_index``
    (int64, 0: which of :attr:`terrains` the sample was taken on).
    """

    @property
    def terrains(self) -> list[ElevationMap]:
        """The terrains the samples lie on, indexed by their ``terrain_index``: this dataset's one."""
        return [self.terrain]

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        item = {key: torch.from_numpy(value) for key, value in self.sample(index).items()}
        item["terrain_index"] = torch.tensor(0)
        return item


class MultiTerrainDataset(Dataset):
    """Several datasets of one camera and sampling, each collected on its own terrain, as one.

    A sample's ``terrain_index`` names its dataset's terrain in :attr:`terrains`, so that the
    self-supervised losses look the ground up where the sample was taken
    (``models.policy.losses.LossTerrain``). The trajectories stay whole for the train/validation
    split (:attr:`sample_trajectories` numbers them across the datasets).
    """

    def __init__(self, paths: Sequence[str | os.PathLike]) -> None:
        if len(paths) < 2:
            raise NoeError("a multi-terrain dataset needs at least two dataset directories")
        self.parts = [NoeDataset(path) for path in paths]
        first = self.parts[0].config
        for path, part in zip(paths[1:], self.parts[1:], strict=True):
            if collection_key(part.config) != collection_key(first):
                raise NoeError(f"{path} was collected with another camera, expert or sampling than {paths[0]}: "
                               "datasets trained together must share them (the path counts may differ)")
        self.config = replace(first, data=replace(first.data, trajectories=sum(p.config.data.trajectories
                                                                                for p in self.parts)))
        """The first dataset's configuration, with the trajectories of all."""
        self.terrains = [part.terrain for part in self.parts]
        self.terrain_id = "+".join(part.terrain_id for part in self.parts)
        self.dataset_id = hashlib.sha256(";".join(p.dataset_id for p in self.parts).encode()).hexdigest()[:12]
        offsets = np.cumsum([0] + [len(p.files) for p in self.parts[:-1]])
        self.sample_trajectories = np.concatenate([p.sample_trajectories + o for p, o in zip(self.parts, offsets,
                                                                                               strict=True)])
        """(len,) which trajectory each sample comes from, numbered across the datasets: split on this."""
        self._starts = np.cumsum([0] + [len(p) for p in self.parts])

    def __len__(self) -> int:
        return int(self._starts[-1])

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        if not -len(self) <= index < len(self):
            raise IndexError(f"sample {index} of a dataset of {len(self)}")
        index = int(index) % len(self)
        k = int(np.searchsorted(self._starts, index, side="right")) - 1
        item = self.parts[k][index - int(self._starts[k])]
        item["terrain_index"] = torch.tensor(k)
        return item


def training_dataset(paths: Sequence[str | os.PathLike]) -> NoeDataset | MultiTerrainDataset:
    """The dataset ``noe train --data`` trains on: one directory as it is, several as one."""
    return NoeDataset(paths[0]) if len(paths) == 1 else MultiTerrainDataset(paths)
