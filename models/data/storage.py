"""The training dataset on disk (paper Section 3.1): its layout, writing and reading, free of torch.

Layout of a dataset directory (written by ``noe collect``, :mod:`models.data.collect`)::

    DATASET/meta.json          format, version, the full NoeConfig, terrain id, resolution, shape
    DATASET/terrain.npy        the terrain grid (ny, nx) float32 the data was collected on
    DATASET/traj_00000.h5      one HDF5 file per feasible expert path, written atomically
    DATASET/traj_00003.skip    a pair the expert found no path for (so a resume skips it)

Each trajectory file holds, for its ``n`` samples (datasets, chunked one sample per chunk so a
random read touches one chunk): ``rgb_forward``/``rgb_tilted`` (n, H, W, 3) uint8, ``depth_m``
(n, H, W) float32, ``position`` (n, 3), ``quaternion_wxyz`` (n, 4), ``yaw`` (n,), ``attitude``
(n, 2), ``heading`` (n, 3) yaw frame / heading_scale, ``label`` (n, N_T, 3) yaw frame,
``label_world`` (n, N_T, 3), ``label_terrain_z`` (n, N_T) = Elevation(x, y) under each label,
``label_collision_cost`` (n, N_T) from ``terrains.CollisionCost``, and the raw expert ``path``
(T, 3); attributes ``pair``, ``start``, ``goal``, ``planning_time_s``, ``expert_iterations``, ``n_samples``.

Files are written to ``*.tmp`` (:mod:`terrains.atomic`) and renamed, so a file that exists is complete: a killed
collection loses only the trajectories in flight, and a restart collects only the missing ones.

Collection workers (in this process or on a Dask cluster, :mod:`models.cluster`) and
``noe collect --inspect`` use this module alone, so they never load torch;
:class:`models.data.dataset.NoeDataset` is the same reader as a PyTorch ``Dataset``.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from terrains.atomic import atomic_path, atomic_write_bytes
from terrains.elevation_map import ElevationMap
from terrains.errors import NoeError
from terrains.io import terrain_id

from ..config import NoeConfig
from ..policy.processing import log_depth, rgb_input

FORMAT = "noe-dataset"
VERSION = 1
META = "meta.json"
TERRAIN = "terrain.npy"
IMAGE_KEYS = ("rgb_forward", "rgb_tilted", "depth_m")
"""Per-sample image datasets; the rest are small vectors."""
COLLECTION_SECTIONS = ("preset", "camera", "expert", "data")
"""The parts of the configuration a collection depends on; the network and training may change."""
COUNTS = ("trajectories", "steep_trajectories", "steep_relief_m")
"""Data fields that say how many paths to collect, and where, not how a sample looks: a dataset may
grow by another count."""
VECTOR_KEYS = ("position", "quaternion_wxyz", "yaw", "attitude", "heading", "label", "label_world",
               "label_terrain_z", "label_collision_cost")


def trajectory_file(root: Path, pair: int, suffix: str = ".h5") -> Path:
    return root / f"traj_{pair:05d}{suffix}"


def write_meta(root: Path, config: NoeConfig, emap: ElevationMap) -> None:
    """Create the dataset directory, or check that an existing one was made with the same inputs."""
    root.mkdir(parents=True, exist_ok=True)
    meta: dict[str, Any] = {"format": FORMAT, "version": VERSION, "config": config.to_dict(),
            "terrain": {"id": terrain_id(emap), "resolution_m": emap.resolution_m,
                        "shape": list(emap.shape), "file": TERRAIN}}
    if (root / META).exists():
        old = read_meta(root)
        if old["terrain"]["id"] != meta["terrain"]["id"]:
            raise NoeError(f"{root} holds data of terrain {old['terrain']['id']}, not {meta['terrain']['id']}: "
                           "use another --out")
        before = NoeConfig.from_dict(old["config"])  # fields added since: their defaults
        if collection_key(before) != collection_key(config):
            raise NoeError(f"{root} was collected with another configuration: use the same preset and settings "
                           "or another --out")
        if all(getattr(before.data, k) == getattr(config.data, k) for k in COUNTS):
            return  # the same collection: the meta (and so the dataset's id) stays as written
    else:
        with atomic_path(root / TERRAIN) as tmp, open(tmp, "wb") as f:
            np.save(f, emap.elevations)
    atomic_write_bytes(root / META, json.dumps(meta, indent=1).encode())


def collection_key(config: NoeConfig) -> dict[str, Any]:
    """What decides how a collection's samples look: :data:`COLLECTION_SECTIONS` without the
    :data:`COUNTS`, as plain JSON types."""
    raw = json.loads(json.dumps(config.to_dict()))
    raw["data"] = {k: v for k, v in raw["data"].items() if k not in COUNTS}
    return {k: raw[k] for k in COLLECTION_SECTIONS}


def read_meta(root: Path) -> dict[str, Any]:
    path = Path(root) / META
    if not path.is_file():
        raise NoeError(f"{root} is not a noe dataset (no {META})")
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise NoeError(f"{path} is unreadable: {exc}") from None
    if meta.get("format") != FORMAT or meta.get("version") != VERSION:
        raise NoeError(f"{path} is not a version-{VERSION} {FORMAT} file")
    return meta


def write_trajectory(path: Path, arrays: dict[str, np.ndarray], attrs: dict[str, Any]) -> None:
    """One trajectory's samples into ``path``, atomically (temp file, fsync, rename)."""
    import h5py

    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        for key, value in arrays.items():
            per_sample = key in IMAGE_KEYS
            f.create_dataset(key, data=value, chunks=(1, *value.shape[1:]) if per_sample else None,
                             compression="lzf" if per_sample else None)
        for key, value in attrs.items():
            f.attrs[key] = value


def mark_skipped(path: Path, reason: str) -> None:
    atomic_write_bytes(path, reason.encode())


class DatasetReader:
    """Samples of a dataset directory as dicts of float32 arrays, processed as the network sees them.

    Only the index (which file, which row) is read up front. A trajectory's file is read whole the
    first time one of its samples is asked for, and its arrays are kept: training then costs one
    read per array and file instead of twelve HDF5 reads a sample, which were two thirds of a
    training step on two cores. After one epoch the dataset is in memory, uncompressed: 10 bytes a
    pixel a sample (1.1 GB for 27 k samples at 64 x 64). No HDF5 handle stays open, so the reader
    may cross ``fork`` into DataLoader workers (each then fills its own copy).
    """

    def __init__(self, path: str | os.PathLike) -> None:
        import h5py

        self.root = Path(path)
        meta = read_meta(self.root)
        self.config: NoeConfig = NoeConfig.from_dict(meta["config"])
        """The configuration the data was collected with."""
        grid = np.load(self.root / meta["terrain"]["file"])
        self.terrain = ElevationMap(grid, meta["terrain"]["resolution_m"])
        """The terrain the data was collected on (ground truth for the self-supervised losses)."""
        self.terrain_id: str = meta["terrain"]["id"]
        self.files = sorted(self.root.glob("traj_*.h5"))
        """Trajectory files, in pair order."""
        counts = []
        for file in self.files:
            with h5py.File(file, "r") as f:
                counts.append(int(f.attrs["n_samples"]))
        self.sample_trajectories = np.repeat(np.arange(len(self.files)), counts)
        """(len,) which trajectory (index into ``files``) each sample comes from: split on this."""
        self._rows = np.concatenate([np.arange(c) for c in counts]) if counts else np.zeros(0, int)
        self._loaded: dict[int, dict[str, np.ndarray]] = {}

    @property
    def dataset_id(self) -> str:
        """Short hash of what was collected: configuration, terrain and sample counts per file."""
        h = hashlib.sha256((self.root / META).read_bytes())
        for file, n in zip(self.files, np.bincount(self.sample_trajectories, minlength=len(self.files)), strict=True):
            h.update(f"{file.name}:{n};".encode())
        return h.hexdigest()[:12]

    def __len__(self) -> int:
        return len(self._rows)

    def sample(self, index: int) -> dict[str, np.ndarray]:
        """Sample ``index``: ``rgb_forward``/``rgb_tilted`` (3, H, W) in [0, 1], ``log_depth`` (1, H, W),
        and the vectors of :data:`VECTOR_KEYS` as float32 (``quaternion_wxyz`` renamed ``quaternion``)."""
        if not -len(self) <= index < len(self):
            raise IndexError(f"sample {index} of a dataset of {len(self)}")
        k, row = self.locate(int(index) % len(self))
        arrays = self.trajectory(k)
        item = {
            "rgb_forward": rgb_input(arrays["rgb_forward"][row]),
            "rgb_tilted": rgb_input(arrays["rgb_tilted"][row]),
            "log_depth": log_depth(arrays["depth_m"][row], self.config.data.log_depth_scale)[None],
        }
        for key in VECTOR_KEYS:
            item[key] = np.array(arrays[key][row], dtype=np.float32)  # a copy: the cache stays as read
        item["quaternion"] = item.pop("quaternion_wxyz")
        return item

    def locate(self, index: int) -> tuple[int, int]:
        """(trajectory, row within it) of sample ``index``."""
        return int(self.sample_trajectories[index]), int(self._rows[index])

    def trajectory(self, k: int) -> dict[str, np.ndarray]:
        """All arrays of trajectory ``k``, read on first use and kept (treat them as read-only)."""
        import h5py

        if k not in self._loaded:
            with h5py.File(self.files[k], "r") as f:
                self._loaded[k] = {key: f[key][()] for key in f}
        return self._loaded[k]

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_loaded"] = {}  # a spawned worker reads the files itself rather than receive a copy by pipe
        return state
