"""How far the renders of a true-size terrain seen at 1/k differ from what the paper policies were trained on.

    .venv/bin/python tests/bench/bench_scaled_renders.py                      # the Jacksboro stand-in, k = 22.2
    .venv/bin/python tests/bench/bench_scaled_renders.py --terrain runs/jacksboro_true.tif --k 20

A policy trained in the paper's world flies a vehicle k times larger in that world's frame: the
true-size terrain divided by k (grid spacing and heights), the vehicle there the paper's own. This
measures what the cameras then see against the training distribution, with the same pose rule on
every terrain: seeded start/goal pairs 50-150 m apart (the collection's), the paper expert's path
between them (a fixed 300 RRT* iterations), a pose every 10 m along it facing the goal with roll and
pitch 0 (how a rollout renders), 64 x 64 images (the lite policies').

- *training*: the default terrain's training quarter, where the shipped policies' data came from;
- *held-out*: its unseen quarters: a second sample of the training distribution, so its distances
  are the size of a difference that does not matter;
- *steep*: a generated terrain of 140 m relief (seed 7): the policies were measured less safe on such
  ground, so its distances are the size of one that does;
- *scaled*: the true-size terrain at 1/k.

Per set: log depth (mean, spread), the share of sky (depth at the far clip), height above the
ground, luminance and colour (mean, spread), image gradient energy. Distances to *training*: the
Wasserstein-1 distance between the pixel distributions of log depth and of luminance, and each
per-image statistic's mean difference in units of its spread over the training images.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

STAND_IN = {"seed": 7, "size_m": 30000.0, "relief_m": 840.0, "resolution_m": 30.0, "feature_m": 6000.0}
"""The generated stand-in for the true-size Jacksboro DEM (as ``bench_fixed_wing``)."""
POSE_SPACING_M = 10.0
STATISTICS = ("log_depth_mean", "log_depth_std", "sky_share", "agl_m", "luminance_mean", "luminance_std",
              "red_mean", "green_mean", "blue_mean", "gradient_energy")


def poses(emap, region, n_pairs: int, seed: int) -> list[tuple[np.ndarray, float]]:  # noqa: ANN001
    """(position, yaw toward the goal) every ``POSE_SPACING_M`` along paper-expert paths in ``region``."""
    from models.expert.planner import ExpertPlanner
    from models.path import Waypoint
    from terrains.polyline import arc_length, points_at

    planner = ExpertPlanner(emap)
    rng = np.random.default_rng(seed)
    out: list[tuple[np.ndarray, float]] = []
    pairs = 0
    while pairs < n_pairs:
        a = region.sample(rng, 1)[0]
        angle, dist = rng.uniform(0, 2 * math.pi), rng.uniform(50.0, 150.0)
        b = a + dist * np.array([math.cos(angle), math.sin(angle)])
        if not region.contains(*b):
            continue
        path = planner.plan(Waypoint(*a), Waypoint(*b), time_s=60.0, seed=pairs, iterations=300)
        pairs += 1
        if not path.feasible:
            continue
        arc = arc_length(path.positions)
        for p in points_at(path.positions, arc, np.arange(0.0, arc[-1], POSE_SPACING_M)):
            out.append((p, math.atan2(b[1] - p[1], b[0] - p[0])))
    return out


def render_statistics(emap, pose_list, camera) -> dict[str, np.ndarray]:  # noqa: ANN001
    """Per-image statistics and the pooled pixels of log depth and luminance."""
    from terrains.camera import quaternion_from_euler
    from terrains.rendering import TerrainRenderer

    rows: dict[str, list[float]] = {name: [] for name in STATISTICS}
    depth_px, lum_px = [], []
    with TerrainRenderer(emap, camera) as renderer:
        for position, yaw in pose_list:
            images = renderer.render(position, quaternion_from_euler(0.0, 0.0, yaw))
            log_depth = np.log(np.clip(images.depth_m, 0.1, camera.max_depth_m))
            rgb = images.rgb_forward.astype(np.float64) / 255.0
            lum = rgb @ np.array([0.299, 0.587, 0.114])
            gy, gx = np.gradient(lum)
            for name, value in (("log_depth_mean", log_depth.mean()), ("log_depth_std", log_depth.std()),
                                ("sky_share", (images.depth_m >= 0.999 * camera.max_depth_m).mean()),
                                ("agl_m", position[2] - float(emap.elevation(position[0], position[1]))),
                                ("luminance_mean", lum.mean()), ("luminance_std", lum.std()),
                                ("red_mean", rgb[..., 0].mean()), ("green_mean", rgb[..., 1].mean()),
                                ("blue_mean", rgb[..., 2].mean()), ("gradient_energy", np.hypot(gx, gy).mean())):
                rows[name].append(float(value))
            depth_px.append(log_depth.ravel())
            lum_px.append(lum.ravel())
    out = {name: np.asarray(values) for name, values in rows.items()}
    out["depth_pixels"], out["luminance_pixels"] = np.concatenate(depth_px), np.concatenate(lum_px)
    return out


def distances(reference: dict[str, np.ndarray], other: dict[str, np.ndarray]) -> dict[str, float]:
    from scipy.stats import wasserstein_distance

    out = {"w1_log_depth": float(wasserstein_distance(reference["depth_pixels"], other["depth_pixels"])),
           "w1_luminance": float(wasserstein_distance(reference["luminance_pixels"], other["luminance_pixels"]))}
    for name in STATISTICS:
        spread = max(float(reference[name].std()), 1e-9)
        out[f"{name}_shift_sd"] = float((other[name].mean() - reference[name].mean()) / spread)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--terrain", type=Path, default=None, help="true-size terrain (default: the stand-in)")
    parser.add_argument("--k", type=float, default=66.67 / 3.0,
                        help="the vehicle's scale over the paper's (default: the fixed-wing's turn radius over 3 m)")
    parser.add_argument("--pairs", type=int, default=12, help="expert paths per set")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()

    from models.config import preset
    from models.vehicle import scaled_terrain
    from terrains import default_terrain, generate_terrain, load_terrain
    from terrains.regions import Region, TerrainSplit

    t0 = time.perf_counter()
    camera = preset("lite").camera
    true_size = generate_terrain(**STAND_IN) if args.terrain is None else load_terrain(args.terrain)
    small = scaled_terrain(true_size, args.k)
    default = default_terrain()
    split = TerrainSplit.of(default, margin_m=30.0)
    steep = generate_terrain(7, relief_m=140.0)
    sx, sy = small.size_m
    sets = {
        "training": (default, split.train),
        "held-out": (default, split.unseen),
        "steep": (steep, TerrainSplit.of(steep, margin_m=30.0).unseen),
        "scaled": (small, Region("scaled", ((30.0, 30.0, sx - 30.0, sy - 30.0),))),
    }
    stats = {}
    for name, (emap, region) in sets.items():
        pose_list = poses(emap, region, args.pairs, seed=1)
        stats[name] = render_statistics(emap, pose_list, camera)
        print(f"{name}: {len(pose_list)} poses", flush=True)
    report = {"k": args.k, "terrain": str(args.terrain or STAND_IN), "scaled_size_m": [sx, sy],
              "scaled_resolution_m": small.resolution_m, "scaled_relief_m": small.z_max - small.z_min,
              "means": {name: {s: float(st[s].mean()) for s in STATISTICS} for name, st in stats.items()},
              "distances": {name: distances(stats["training"], st) for name, st in stats.items() if name != "training"},
              "seconds": time.perf_counter() - t0, "load_average": os.getloadavg()}
    print(f"\ntrue-size terrain at 1/{args.k:.3g}: {sx:.0f} m x {sy:.0f} m at {small.resolution_m:.3g} m, "
          f"relief {report['scaled_relief_m']:.1f} m")
    print("| set | " + " | ".join(STATISTICS) + " |")
    print("| --- |" + " ---: |" * len(STATISTICS))
    for name, means in report["means"].items():
        print(f"| {name} | " + " | ".join(f"{means[s]:.3f}" for s in STATISTICS) + " |")
    keys = ["w1_log_depth", "w1_luminance"] + [f"{s}_shift_sd" for s in STATISTICS]
    print("\n| against training | " + " | ".join(keys) + " |")
    print("| --- |" + " ---: |" * len(keys))
    for name, d in report["distances"].items():
        print(f"| {name} | " + " | ".join(f"{d[k]:.3f}" for k in keys) + " |")
    load = report["load_average"]
    print(f"\n{report['seconds']:.0f} s; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores")
    if args.json is not None:
        args.json.write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
