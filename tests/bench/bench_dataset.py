"""Benchmark of reading training batches from a collected dataset: the reader against per-sample HDF5 reads.

    .venv/bin/python tests/bench/bench_dataset.py --data runs/repro/t1200full/dataset [--batches 200]

Batches of 32 in shuffled order through a DataLoader in this process (how ``fit`` reads), over
the whole dataset: ``NoeDataset`` reads a trajectory's file whole the first time one of its
samples is asked for and keeps its arrays (first pass: every file once; later passes: memory).
The baseline, measured in the same run, opens each file once and reads every sample's twelve
arrays from HDF5 (how the reader worked before, 2026-12-20). Prints ms per batch and the ratio.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from models.data.dataset import NoeDataset  # noqa: E402
from models.data.storage import VECTOR_KEYS  # noqa: E402
from models.policy.processing import log_depth, rgb_input  # noqa: E402


class PerSampleReads(Dataset):
    """The baseline: one open handle per file, each sample's arrays read from it one by one."""

    def __init__(self, dataset: NoeDataset) -> None:
        self.dataset = dataset
        self.handles: dict[int, Any] = {}

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        import h5py

        k, row = self.dataset.locate(index)
        if k not in self.handles:
            self.handles[k] = h5py.File(self.dataset.files[k], "r")
        f = self.handles[k]
        item = {"rgb_forward": rgb_input(f["rgb_forward"][row]), "rgb_tilted": rgb_input(f["rgb_tilted"][row]),
                "log_depth": log_depth(f["depth_m"][row], self.dataset.config.data.log_depth_scale)[None]}
        item |= {key: np.asarray(f[key][row], dtype=np.float32) for key in VECTOR_KEYS}
        item["quaternion"] = item.pop("quaternion_wxyz")
        return {key: torch.from_numpy(value) for key, value in item.items()}


def ms_per_batch(dataset: Dataset, batches: int, seed: int) -> float:
    loader = DataLoader(dataset, batch_size=32, shuffle=True, generator=torch.Generator().manual_seed(seed))
    t0 = time.perf_counter()
    for n, _ in enumerate(loader, start=1):
        if n == batches:
            break
    return 1000 * (time.perf_counter() - t0) / n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--batches", type=int, default=200, help="batches a row is timed over")
    args = parser.parse_args()
    torch.set_num_threads(1)
    reader = NoeDataset(args.data)
    print(f"{len(reader)} samples in {len(reader.files)} files; {args.batches} batches of 32 a row\n")
    baseline = ms_per_batch(PerSampleReads(NoeDataset(args.data)), args.batches, seed=0)
    first = ms_per_batch(reader, args.batches, seed=1)
    every = [reader.trajectory(k) for k in range(len(reader.files))]  # the rest of the first pass
    later = ms_per_batch(reader, args.batches, seed=2)
    megabytes = sum(a.nbytes for arrays in every for a in arrays.values()) / 1e6
    print("| reading | ms per batch | vs per-sample reads |\n| --- | ---: | ---: |")
    print(f"| per-sample HDF5 reads (before) | {baseline:.1f} | 1.00x |")
    print(f"| reader, first pass (each file read whole) | {first:.1f} | {baseline / first:.2f}x |")
    print(f"| reader, later passes (from memory) | {later:.1f} | {baseline / later:.2f}x |")
    print(f"\nkept in memory after a pass: {megabytes:.0f} MB")


if __name__ == "__main__":
    main()
