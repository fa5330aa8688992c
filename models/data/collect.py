"""Data collection (paper Section 3.1): expert paths on the training quarter, rendered into samples.

For pair ``k`` (drawn from ``seed`` and ``k`` alone, so a restart redraws the same pairs): a start
and a goal ``min_pair_distance_m``..``max_pair_distance_m`` apart inside
``TerrainSplit.of(emap).train`` (``edge_margin_m`` from the map's edge), both at the middle of
the elevation layers; the expert plans with ``DataConfig.expert_iterations`` RRT* iterations
(seeded by ``seed + k``, so the path does not depend on the machine's load; ``expert_time_s``
only caps it) or, without a count, for ``expert_time_s``; a feasible path becomes samples every
``sample_every_m``
(:mod:`models.data.samples`), each rendered into its three images, with the ground truth the losses
need (terrain elevation and collision cost under the labels); the trajectory is written as one
atomic HDF5 file (:mod:`models.data.storage`). An infeasible pair leaves a ``.skip`` marker and the next
pair is tried, so ``trajectories`` counts feasible paths (at most ``MAX_ATTEMPTS_PER_PATH`` times
as many pairs are tried).

With several workers, a trajectory is one task on a Dask cluster (:mod:`models.cluster`): each
worker process holds its own expert and renderer (a GL context per process) for the whole run, so
planning and rendering both run in parallel; the worker sends the trajectory file back, and this
process stores it under the pair's name, so a dataset collected on a cluster is the one a local
collection writes. A worker that dies has its pair run again elsewhere; an interrupted collection
resumes from the files stored, losing only the pairs in flight.
"""

from __future__ import annotations

import tempfile
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from terrains.atomic import atomic_write_bytes
from terrains.collision import CollisionCost
from terrains.elevation_map import ElevationMap
from terrains.errors import NoeError
from terrains.regions import Region, TerrainSplit

from ..config import NoeConfig
from ..path import Waypoint
from .samples import samples_of_path
from .storage import mark_skipped, trajectory_file, write_meta, write_trajectory

MAX_ATTEMPTS_PER_PATH = 4
"""Pairs tried per wanted feasible path before collection gives up."""
PAIR_SEED_STREAM = 7_041
"""Separates the pair-drawing random stream from others seeded with the same user seed."""


@dataclass(frozen=True)
class TrajectoryResult:
    """What one pair produced."""

    pair: int
    """The pair's index (its file name)."""
    feasible: bool
    """Whether the expert found a path (else a ``.skip`` marker was written)."""
    n_samples: int
    """Samples written for it."""
    planning_s: float
    """Expert time."""
    rendering_s: float
    """Time to render its samples."""


@dataclass(frozen=True)
class CollectionSummary:
    """Counts of one ``collect`` call."""

    feasible: int
    """Feasible trajectories present in the dataset at the end."""
    samples_written: int
    """Samples written by this call."""
    resumed: int
    """Trajectories (feasible or skipped) that were already there."""
    skipped: int
    """Pairs the expert found no path for, in this call."""
    seconds: float


def draw_pair(region: Region, pair: int, seed: int, min_m: float, max_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Start and goal (x, y) of pair ``pair``: uniform in ``region``, ``min_m``..``max_m`` apart."""
    rng = np.random.default_rng([PAIR_SEED_STREAM, seed, pair])
    for _ in range(10_000):
        start, goal = region.sample(rng, 2)
        if min_m <= np.linalg.norm(goal - start) <= max_m:
            return start, goal
    raise NoeError(f"the training region {region.bounds} has no two points {min_m:g}..{max_m:g} m apart")


class TrajectoryCollector:
    """Everything one process needs to turn a pair into a trajectory file; built once per worker."""

    def __init__(self, emap: ElevationMap, config: NoeConfig, root: Path, seed: int) -> None:
        from terrains.rendering import TerrainRenderer

        from ..expert.planner import ExpertPlanner

        self.emap, self.config, self.root, self.seed = emap, config, root, seed
        self.region = TerrainSplit.of(emap, margin_m=config.data.edge_margin_m).train
        self.expert = ExpertPlanner(emap, config.expert)
        self.renderer = TerrainRenderer(emap, config.camera)
        self.collision = CollisionCost(emap)

    def collect(self, pair: int) -> TrajectoryResult:
        data = self.config.data
        start, goal = draw_pair(self.region, pair, self.seed, data.min_pair_distance_m, data.max_pair_distance_m)
        path = self.expert.plan(Waypoint(*start), Waypoint(*goal), time_s=data.expert_time_s, seed=self.seed + pair,
                                iterations=data.expert_iterations)
        if not path.feasible:
            mark_skipped(trajectory_file(self.root, pair, ".skip"), path.reason)
            return TrajectoryResult(pair, False, 0, path.planning_time_s, 0.0)
        t0 = time.perf_counter()
        arrays = self.sample_arrays(path.positions, path.quaternions_wxyz)
        rendering_s = time.perf_counter() - t0
        attrs: dict[str, Any] = {"pair": pair, "start": start, "goal": goal, "planning_time_s": path.planning_time_s,
                                 "expert_iterations": int(path.extras["iterations"] or 0),
                                 "n_samples": len(arrays["position"])}
        write_trajectory(trajectory_file(self.root, pair), arrays, attrs)
        return TrajectoryResult(pair, True, attrs["n_samples"], path.planning_time_s, rendering_s)

    def sample_arrays(self, positions: np.ndarray, quaternions: np.ndarray) -> dict[str, np.ndarray]:
        """The stored arrays of an expert path: its samples, their images and ground truth."""
        samples = samples_of_path(positions, quaternions, self.config.data)
        images = [self.renderer.render(s.position, s.quaternion_wxyz) for s in samples]
        label_world = np.stack([s.label_world for s in samples])
        arrays = {
            "rgb_forward": np.stack([im.rgb_forward for im in images]),
            "rgb_tilted": np.stack([im.rgb_tilted for im in images]),
            "depth_m": np.stack([im.depth_m for im in images]),
            "position": np.stack([s.position for s in samples]),
            "quaternion_wxyz": np.stack([s.quaternion_wxyz for s in samples]),
            "yaw": np.array([s.yaw for s in samples]),
            "attitude": np.stack([s.attitude for s in samples]),
            "heading": np.stack([s.heading for s in samples]),
            "label": np.stack([s.label for s in samples]),
            "label_world": label_world,
            "label_terrain_z": np.asarray(self.emap.elevation(label_world[..., 0], label_world[..., 1])),
            "label_collision_cost": self.collision.cost(label_world),
            "path": np.asarray(positions, dtype=np.float64),
        }
        return arrays

    def close(self) -> None:
        self.renderer.close()


class ScratchCollector:
    """A cluster worker's :class:`TrajectoryCollector`: it writes into a scratch directory, and each
    file goes back to the client as bytes, so workers need no filesystem shared with the dataset."""

    def __init__(self, emap: ElevationMap, config: NoeConfig, seed: int) -> None:
        self._scratch = tempfile.TemporaryDirectory(prefix="noe-collect-")
        self.collector = TrajectoryCollector(emap, config, Path(self._scratch.name), seed)

    def collect(self, pair: int) -> tuple[TrajectoryResult, bytes]:
        """Collect ``pair``; its trajectory file (or ``.skip`` marker) as bytes, removed here."""
        result = self.collector.collect(pair)
        path = trajectory_file(self.collector.root, pair, ".h5" if result.feasible else ".skip")
        data = path.read_bytes()
        path.unlink()
        return result, data

    def close(self) -> None:
        self.collector.close()
        self._scratch.cleanup()


def _collect_task(run: str, pair: int) -> tuple[TrajectoryResult, bytes]:
    """One trajectory on a cluster worker, with the worker's collector for this run."""
    from ..cluster import run_state

    collector: ScratchCollector = run_state(run)
    return collector.collect(pair)


def done_pairs(root: Path) -> tuple[set[int], set[int]]:
    """Pairs with a complete trajectory file, and pairs marked infeasible."""
    feasible = {int(p.stem.split("_")[1]) for p in root.glob("traj_*.h5")}
    skipped = {int(p.stem.split("_")[1]) for p in root.glob("traj_*.skip")}
    return feasible, skipped


def collect(emap: ElevationMap, config: NoeConfig, root: str | Path, *, trajectories: int, workers: int = 1,
            cluster: str | None = None, seed: int = 0,
            progress: Callable[[TrajectoryResult], None] | None = None) -> CollectionSummary:
    """Collect until ``root`` holds ``trajectories`` feasible paths; resumes what is there.

    By default this process collects; with ``workers`` > 1 a local Dask cluster of that many
    worker processes does, and with ``cluster`` (a scheduler's address) a running Dask cluster
    (``workers`` is then the cluster's business). Either way this process writes every file.
    """
    if trajectories < 1 or workers < 1:
        raise NoeError(f"need trajectories >= 1 and workers >= 1, got {trajectories} and {workers}")
    root = Path(root)
    write_meta(root, config, emap)
    for stale in root.glob("*.tmp"):  # left by a killed run: never complete, never read
        stale.unlink()
    feasible, skipped = done_pairs(root)
    resumed = len(feasible) + len(skipped)
    todo = (k for k in range(trajectories * MAX_ATTEMPTS_PER_PATH) if k not in feasible | skipped)
    t0, written, new_skips = time.perf_counter(), 0, 0

    def account(result: TrajectoryResult) -> None:
        nonlocal written, new_skips
        (feasible if result.feasible else skipped).add(result.pair)
        written += result.n_samples
        new_skips += not result.feasible
        if progress is not None:
            progress(result)

    if workers == 1 and cluster is None:
        collector = TrajectoryCollector(emap, config, root, seed)
        try:
            for pair in todo:
                if len(feasible) >= trajectories:
                    break
                account(collector.collect(pair))
        finally:
            collector.close()
    else:
        _collect_on_cluster(emap, config, root, seed, workers, cluster, todo,
                            lambda n: len(feasible) + n < trajectories, account)
    return CollectionSummary(len(feasible), written, resumed, new_skips, time.perf_counter() - t0)


def _collect_on_cluster(emap: ElevationMap, config: NoeConfig, root: Path, seed: int, workers: int,
                        address: str | None, todo: Iterator[int], want_more: Callable[[int], bool],
                        account: Callable[[TrajectoryResult], None]) -> None:
    """A trajectory per task on a Dask cluster; each file is stored here, atomically, as it arrives."""
    from ..cluster import WorkerRun, open_cluster, run_tasks

    run = WorkerRun(f"noe-collect-{uuid.uuid4().hex[:8]}", partial(ScratchCollector, emap, config, seed))
    with open_cluster(workers=workers, address=address) as client:
        for result, data in run_tasks(client, run, _collect_task, todo, want_more=want_more):
            atomic_write_bytes(trajectory_file(root, result.pair, ".h5" if result.feasible else ".skip"), data)
            account(result)

