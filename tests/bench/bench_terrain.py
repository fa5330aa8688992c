"""Terrain-layer timings on one core, each against a baseline measured in the same run.

    .venv/bin/python tests/bench/bench_terrain.py [--repeats 7]

Prints a markdown table of medians, wall-clock and process CPU time (the work is single-threaded:
on a shared machine the CPU time is the one-core figure, the wall time what a user waits). Baselines: loading the shipped default terrain (what
``default_terrain()`` does instead of generating), scipy's ``RegularGridInterpolator`` for the
bilinear lookup, the full-resolution mesh for the decimated one, and a scipy ``cKDTree`` over
the terrain's point cloud (query bounded at r_out) for the collision cost's nearest-node scan.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def median_s(fn, repeats: int) -> tuple[float, float]:
    """Median wall and CPU seconds of ``fn()``; on a shared machine the CPU time is the fair one-core figure."""
    fn()  # warm caches and lazy imports
    wall, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return statistics.median(wall), statistics.median(cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()

    from scipy.interpolate import RegularGridInterpolator
    from scipy.spatial import cKDTree

    from terrains import default_terrain, generate_terrain, load_terrain
    from terrains.collision import CollisionCost
    from terrains.io import DEFAULT_TERRAIN_PATH
    from terrains.mesh import terrain_mesh
    from terrains.point_cloud import PointCloud

    emap = default_terrain()
    rng = np.random.default_rng(0)
    n = 1_000_000
    x, y = rng.uniform(0, 820, n), rng.uniform(0, 820, n)
    gx, gy = emap.grid_xy()
    interp = RegularGridInterpolator((gy, gx), emap.elevations, method="linear")
    yx = np.column_stack([y, x])
    xy = rng.uniform(0, 820, (100_000, 2))
    pts = np.column_stack([xy, emap.elevation(xy[:, 0], xy[:, 1]) + rng.uniform(-1, 20, 100_000)])
    cost = CollisionCost(emap)
    cloud = PointCloud.from_elevation_map(emap).points
    tree = cKDTree(cloud)

    rows = [
        ("generate the default terrain (821x821)", lambda: generate_terrain(),
         "load terrains/data/default.npz", lambda: load_terrain(DEFAULT_TERRAIN_PATH)),
        ("mesh, 32k-face budget", lambda: terrain_mesh(emap, max_faces=32_000),
         "mesh, every cell (1.35 M faces)", lambda: terrain_mesh(emap)),
        ("elevation(x, y), 1e6 points", lambda: emap.elevation(x, y),
         "scipy RegularGridInterpolator", lambda: interp(yx)),
        ("collision cost, 1e5 points (-1..20 m above ground)", lambda: cost.cost(pts),
         "scipy cKDTree query bounded at r_out", lambda: tree.query(pts, k=1, distance_upper_bound=5.0)),
        ("collision cost: set-up per terrain", lambda: CollisionCost(emap),
         "build the cKDTree of the node cloud", lambda: cKDTree(cloud)),
    ]
    print(f"load average at start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; medians of {args.repeats}\n")
    print("| operation | wall | CPU | baseline | wall | CPU | ratio (baseline / ours, CPU) |")
    print("| --- | ---: | ---: | --- | ---: | ---: | ---: |")
    for name, fn, base_name, base_fn in rows:
        tw, tc = median_s(fn, args.repeats)
        bw, bc = median_s(base_fn, args.repeats)
        print(f"| {name} | {tw * 1e3:.1f} ms | {tc * 1e3:.1f} ms | {base_name} | {bw * 1e3:.1f} ms | "
              f"{bc * 1e3:.1f} ms | {bc / max(tc, 1e-9):.3g}x |")


if __name__ == "__main__":
    main()
