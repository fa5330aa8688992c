"""``noe reproduce``: terrain -> collect -> train bc and ours -> evaluate, end to end and resumable.

    noe reproduce --preset lite --out runs/lite
    noe reproduce --preset lite --out runs/small --set data.trajectories=80 --set train.epochs=12 --pairs 20
    noe reproduce --preset lite --out runs/lite-seed1 --run-seed 1    # an independent reproduction
    noe reproduce --preset lite --vehicle fixed-wing --out runs/fw    # policies of a real aircraft's own

The run directory holds one output per stage — ``terrain.tif``, ``dataset/``, with the preset's
``steep_trajectories`` also ``steep_terrain.tif`` and ``steep_dataset/``, ``bc.pt``, ``ours.pt``,
``eval/results.json`` — and a stage whose output is complete is skipped, so an
interrupted run picks up where it stopped: collection resumes its trajectory files, training
resumes a checkpoint with fewer epochs than asked (it is written after every epoch). The stages
that parallelise — collection (a trajectory per task) and the expert's evaluation pairs (a pair
per task) — run on ``--workers`` local processes or on the Dask cluster at ``--cluster``;
training runs here (across machines: ``torchrun``, see ``models.policy.training``). Each stage
calls the same library functions as its command (``noe terrain generate``, ``noe collect``,
``noe train``, ``noe evaluate``). Stage and total wall times go to stderr and ``reproduce.json``,
with the settings and the run's whole configuration.

The terrain is the embedded default one (``terrains.default_terrain``) unless a seed is given, so
the shipped checkpoints and ``noe evaluate`` on the default terrain agree. The steep terrain is
generated with seed ``STEEP_TERRAIN_SEED`` + the run seed, and collected on with that seed too:
run seed 0 makes the training study's ``steep4`` data. The evaluation stays on the first terrain.

For a vehicle larger than the paper's (``--vehicle``), the run trains in that vehicle's world scaled
down to the paper's turn radius (``models.vehicle.training_config_for``), on true-size generated
country (:data:`COUNTRY`): ``terrain.tif`` and (for ``steep_trajectories``) ``second_terrain.tif`` are
seeds ``COUNTRY_SEED`` + the run seed and that + ``SECOND_COUNTRY_SEED_OFFSET``, at true size; their
datasets (``dataset/``, ``second_dataset/``) hold them divided by k, as the policies see them. The
evaluation is at true size on the first terrain, for the vehicle, with the paper's pair distances
times k.
"""

from __future__ import annotations

import functools
import json
import os
import resource
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from terrains.atomic import atomic_write_bytes
from terrains.elevation_map import ElevationMap
from terrains.errors import NoeError

from ..config import NoeConfig, check_policy_camera, preset
from ..vehicle import VehicleProfile, scaled_terrain, training_config_for
from .runs import machine_cores

STEEP_TERRAIN_SEED = 4
"""The steep training terrain's seed at run seed 0 (the study's ``steep4``: 30.6 degrees mean slope)."""
COUNTRY = {"size_m": 30000.0, "relief_m": 840.0, "resolution_m": 30.0, "feature_m": 6000.0}
"""The true-size country a reproduction for a vehicle larger than the paper's generates its terrains
from (``terrains.generate_terrain``'s arguments): the extent, relief and grid of the Jacksboro DEM,
the real terrain its policies are evaluated on, with hills 6 km across."""
COUNTRY_SEED = 100
"""The first true-size training terrain's seed at run seed 0 (the benchmarks' unseen stand-in is seed 7)."""
SECOND_COUNTRY_SEED_OFFSET = 1000
"""The second true-size training terrain (in place of the steep one) is the first's seed plus this."""


@dataclass(frozen=True)
class ReproduceSettings:
    """What one reproduction runs: a configuration, and where and how its stages run."""

    config: NoeConfig = field(default_factory=lambda: preset("lite"))
    """The run's configuration: a preset, ``lite`` (CPU) or ``paper`` (GPU), with any ``--config`` /
    ``--set`` put in (``models.config_overrides``); ``run_seed`` sets its training seed."""
    out: Path = Path("runs/lite")
    """Run directory; stage outputs inside it."""
    workers: int = field(default_factory=machine_cores)
    """Local processes that collect, and that plan the expert's evaluation pairs."""
    cluster: str | None = None
    """A running Dask scheduler's address: collection and the expert's pairs run there instead."""
    terrain_seed: int | None = None
    """Generate a terrain with this seed; ``None``: the embedded default terrain."""
    pairs: int = 20
    """Evaluation start/goal pairs."""
    seed: int = 0
    """Seed of the evaluation pairs."""
    expert_time_s: float = 10.0
    """Expert budget per evaluation pair (README's Table 1's)."""
    run_seed: int = 0
    """Seed of the reproduction itself: the collection's pairs and expert, and the training's
    split, initialisation and shuffling. Different seeds are independent reproductions."""
    expert_cache: Path | None = None
    """Reuse the evaluation expert's answers from this file (``noe evaluate --expert-cache``)."""
    vehicle: VehicleProfile | None = None
    """The vehicle the policies are for; ``None``: the preset's, the paper's."""

    def run_config(self) -> NoeConfig:
        """The configuration every stage uses: :attr:`config` (for :attr:`vehicle`) trained with the run seed."""
        config = self.config if self.vehicle is None else training_config_for(self.vehicle, self.config)
        return replace(config, train=replace(config.train, seed=self.run_seed))

    @property
    def scale(self) -> float:
        """k: how many times larger than the preset's vehicle the run's is (1: the paper's)."""
        return self.run_config().expert.vehicle_scale

    def log(self) -> dict[str, Any]:
        """The settings as ``reproduce.json`` records them, the whole run configuration included."""
        return {"out": str(self.out), "workers": self.workers, "cluster": self.cluster,
                "terrain_seed": self.terrain_seed, "pairs": self.pairs, "seed": self.seed,
                "expert_time_s": self.expert_time_s, "run_seed": self.run_seed,
                "expert_cache": None if self.expert_cache is None else str(self.expert_cache),
                "vehicle": None if self.vehicle is None else self.vehicle.name,
                "config": self.run_config().to_dict()}


def cpu_seconds() -> float:
    """CPU time of this process and its finished children (collection workers), user and system."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _stage(name: str, done: bool, run: Callable[[], Any], timings: dict[str, float],
           cpu: dict[str, float]) -> None:
    """Run one stage unless ``done``; its wall time goes to ``timings``, its CPU time to ``cpu``.

    On a shared machine the wall time depends on the others' load; the CPU time (about the wall
    time the stage would take on idle cores, divided by how many it keeps busy) does not.
    """
    if done:
        print(f"noe reproduce: {name}: output exists, skipped", file=sys.stderr)
        timings[name] = cpu[name] = 0.0
        return
    print(f"noe reproduce: {name} ...", file=sys.stderr)
    t0, c0 = time.perf_counter(), cpu_seconds()
    run()
    timings[name], cpu[name] = time.perf_counter() - t0, cpu_seconds() - c0
    print(f"noe reproduce: {name} done in {timings[name]:.0f} s ({cpu[name]:.0f} s CPU)", file=sys.stderr)


def stage_terrain(settings: ReproduceSettings, path: Path) -> ElevationMap:
    from terrains import default_terrain, generate_terrain, save_terrain

    if settings.scale != 1:
        seed = COUNTRY_SEED + settings.run_seed if settings.terrain_seed is None else settings.terrain_seed
        return stage_country(seed, path)
    emap = default_terrain() if settings.terrain_seed is None else generate_terrain(settings.terrain_seed)
    save_terrain(emap, path)
    return emap


def stage_steep_terrain(config: NoeConfig, seed: int, path: Path) -> ElevationMap:
    from terrains import generate_terrain, save_terrain

    emap = generate_terrain(seed, relief_m=config.data.steep_relief_m)
    save_terrain(emap, path)
    return emap


def stage_country(seed: int, path: Path) -> ElevationMap:
    from terrains import generate_terrain, save_terrain

    emap = generate_terrain(seed, **COUNTRY)
    save_terrain(emap, path)
    return emap


def second_terrain(settings: ReproduceSettings, config: NoeConfig
                   ) -> tuple[str, int, Callable[[Path], ElevationMap]]:
    """The second training terrain's name, seed and maker: the steep one for the paper's vehicle,
    another seed of the true-size country for a larger one."""
    if settings.scale != 1:
        seed = COUNTRY_SEED + settings.run_seed + SECOND_COUNTRY_SEED_OFFSET
        return "second", seed, functools.partial(stage_country, seed)
    seed = STEEP_TERRAIN_SEED + settings.run_seed
    return "steep", seed, functools.partial(stage_steep_terrain, config, seed)


def world_terrain(path: Path, k: float) -> ElevationMap:
    """The terrain file at ``path`` as the run's policies see it: divided by k (itself at k = 1)."""
    from terrains import load_terrain

    emap = load_terrain(path)
    return emap if k == 1 else scaled_terrain(emap, k)


def stage_collect(emap: ElevationMap, config: NoeConfig, root: Path, workers: int, cluster: str | None,
                  seed: int = 0, trajectories: int | None = None) -> None:
    """Collect ``trajectories`` feasible expert paths (default: the preset's count) into ``root``."""
    from tqdm import tqdm

    from ..data.collect import collect, done_pairs

    wanted = config.data.trajectories if trajectories is None else trajectories
    have = len(done_pairs(root)[0]) if root.is_dir() else 0
    with tqdm(total=wanted, initial=have, desc="collect", unit="path") as bar:
        summary = collect(emap, config, root, trajectories=wanted, workers=workers, cluster=cluster, seed=seed,
                          progress=lambda r: bar.update(int(r.feasible)))
    if summary.feasible < wanted:
        raise NoeError(f"collection ended with {summary.feasible} of {wanted} feasible paths")


def collected(root: Path, trajectories: int) -> bool:
    from ..data.collect import done_pairs

    return root.is_dir() and len(done_pairs(root)[0]) >= trajectories


def trained_epochs(path: Path) -> int:
    """Epochs a checkpoint has finished, 0 when there is none."""
    from ..policy.checkpoint import load_checkpoint

    return int(load_checkpoint(path)["epoch"]) if path.is_file() else 0


def stage_train(data: Sequence[Path], config: NoeConfig, method: str, out: Path, depth_from: Path | None = None,
                threads: int | None = None, until_epoch: int | None = None) -> None:
    """Train ``method`` on the dataset directories ``data`` (several: one per terrain) with the run's
    training configuration (up to ``until_epoch`` when given); ``depth_from`` supplies the depth stage,
    ``threads`` caps torch's threads (two trainings side by side: one each)."""
    import torch

    from ..data.dataset import training_dataset
    from ..policy.training import fit

    if threads is not None:
        torch.set_num_threads(threads)

    dataset = training_dataset(data)
    run_config = replace(dataset.config, preset=config.preset, policy=config.policy, train=config.train)
    resume = out.is_file()
    fit(dataset, run_config, method=method, out=out, resume=resume,  # type: ignore[arg-type]
        depth_from=None if resume else depth_from, until_epoch=until_epoch)


def stage_train_both(data: Sequence[Path], config: NoeConfig, checkpoints: dict[str, Path]) -> None:
    """The depth stage (in bc's checkpoint) on every core, then the joint trainings of bc and ours
    (which takes bc's depth stage) side by side in two processes, one torch thread each.

    One training of this small network uses two cores almost fully (a depth step 171 -> 90 ms
    from one thread to two), so the shared stage runs alone and the two joint stages together.
    """
    import multiprocessing

    context = multiprocessing.get_context("spawn")

    def run(*processes: multiprocessing.process.BaseProcess) -> None:
        for process in processes:
            process.start()
        for process in processes:
            process.join()
        if any(process.exitcode for process in processes):
            raise NoeError(f"training stopped (exit {', '.join(str(p.exitcode) for p in processes)}); run the "
                           "same command again to resume")

    depth_epochs = config.train.depth_epochs
    if trained_epochs(checkpoints["bc"]) < depth_epochs:
        run(context.Process(target=stage_train, args=(data, config, "bc", checkpoints["bc"], None, None, depth_epochs)))
    run(context.Process(target=stage_train, args=(data, config, "bc", checkpoints["bc"], None, 1)),
        context.Process(target=stage_train, args=(data, config, "ours", checkpoints["ours"], checkpoints["bc"], 1)))


def evaluated(eval_dir: Path, settings: ReproduceSettings) -> bool:
    """Whether ``eval_dir`` holds this run's evaluation: ``results.json`` exists (it is written last,
    atomically) and was made with the same pairs, seed and expert budget."""
    path = eval_dir / "results.json"
    if not path.is_file():
        return False
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    asked = {"pairs": settings.pairs, "seed": settings.seed, "expert_time_s": settings.expert_time_s}
    return {key: doc.get(key) for key in asked} == asked


def reproduce(settings: ReproduceSettings) -> dict[str, Any]:
    """Run every stage not yet done; returns the evaluation's ``results.json`` document."""
    from terrains import load_terrain

    from ..policy import network  # noqa: F401  torchvision before any GL context: importing it after one segfaults
    from .results import evaluate_to_dir

    out = settings.out
    config = settings.run_config()
    check_policy_camera(config.camera)  # refused before the collection, not after it
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, float] = {}
    cpu: dict[str, float] = {}
    t0, load0 = time.perf_counter(), os.getloadavg()
    terrain_path, data_root = out / "terrain.tif", out / "dataset"
    k = settings.scale
    _stage("terrain", terrain_path.is_file(), lambda: stage_terrain(settings, terrain_path), timings, cpu)
    emap = world_terrain(terrain_path, k)
    _stage("collect", collected(data_root, config.data.trajectories),
           lambda: stage_collect(emap, config, data_root, settings.workers, settings.cluster,
                                 settings.run_seed), timings, cpu)
    data = [data_root]
    second = config.data.steep_trajectories
    if second:
        name, seed, make = second_terrain(settings, config)
        path, root = out / f"{name}_terrain.tif", out / f"{name}_dataset"
        _stage(f"{name} terrain", path.is_file(), lambda: make(path), timings, cpu)
        _stage(f"collect {name}", collected(root, second),
               lambda: stage_collect(world_terrain(path, k), config, root, settings.workers, settings.cluster,
                                     seed, second), timings, cpu)
        data.append(root)
    checkpoints = {m: out / f"{m}.pt" for m in ("bc", "ours")}
    if config.train.depth_epochs:
        _stage("train bc and ours", all(trained_epochs(c) >= config.train.total_epochs for c in checkpoints.values()),
               lambda: stage_train_both(data, config, checkpoints), timings, cpu)
    for method, ckpt in checkpoints.items():
        _stage(f"train {method}", trained_epochs(ckpt) >= config.train.total_epochs,
               functools.partial(stage_train, data, config, method, ckpt), timings, cpu)
    eval_dir = out / "eval"
    _stage("evaluate", evaluated(eval_dir, settings),
           lambda: evaluate_to_dir(load_terrain(terrain_path), checkpoints, eval_dir, pairs=settings.pairs,
                                   seed=settings.seed, expert_time_s=settings.expert_time_s,
                                   expert_cache=settings.expert_cache, workers=settings.workers,
                                   cluster=settings.cluster, vehicle=settings.vehicle,
                                   distance_m=(50.0 * k, 100.0 * k)),
           timings, cpu)
    total = time.perf_counter() - t0
    log = {"settings": settings.log(), "stage_seconds": timings, "total_seconds": total, "stage_cpu_seconds": cpu,
           "total_cpu_seconds": sum(cpu.values()), "load_average_start": load0, "load_average_end": os.getloadavg()}
    atomic_write_bytes(out / "reproduce.json", (json.dumps(log, indent=2) + "\n").encode())
    print(f"noe reproduce: total wall time {total / 60:.1f} min, CPU {sum(cpu.values()) / 60:.1f} min, "
          f"load average {load0[0]:.1f} at the start, {os.getloadavg()[0]:.1f} at the end "
          f"({', '.join(f'{k} {v:.0f} s' for k, v in timings.items())})", file=sys.stderr)
    return json.loads((eval_dir / "results.json").read_text())
