"""What depth error an image size allows: the true depth blurred by one pixel, scored like a policy.

    .venv/bin/python tests/bench/bench_depth_floor.py                 # 64, 128 and 224 pixels, Table-1 starts
    .venv/bin/python tests/bench/bench_depth_floor.py --sizes 64 96 --pairs 100 --seed 1
    .venv/bin/python tests/bench/bench_depth_floor.py --anatomy models/checkpoints/bc.onnx --pairs 100 --seed 1
    .venv/bin/python tests/bench/bench_depth_floor.py --regions models/checkpoints/bc.onnx --pairs 100
    .venv/bin/python tests/bench/bench_depth_floor.py --samples models/checkpoints/bc.onnx runs/data30

Issue 18 asks for depth within 3 m (the paper's metric, mean |error| on terrain pixels), AbsRel <= 0.10
and δ<1.25 >= 0.90. A network's depth is at best sharp to about a pixel, and at a ridgeline one pixel
spans from the near slope to terrain hundreds of metres behind it. So this renders the cameras at
each evaluation start exactly as ``noe evaluate`` does (at the start, yawed to the goal, level; the
training renderer), takes the *true* log depth blurred by a 3 x 3 mean (one pixel each way) as the
"prediction", and scores it with ``models.evaluation.metrics.depth_metrics``: what a network that is
perfect but for one pixel of blur would score at that image size. Prints a markdown table.

``--anatomy POLICY`` instead scores a policy's depth at the same starts and splits its error by the
distance from the skyline (pixels to the nearest sky pixel) and by the true depth: whether the error
sits at the ridgelines, where the floor is, or everywhere. It also splits the log-depth error of each
image into its mean (a wrong scale of the whole image) and the rest (a wrong shape: Eigen et al.'s
scale-invariant error), and scores the depth once more after the usual median scaling of monocular
depth evaluation (each image's prediction times median(truth) / median(prediction)): how much of the
error one number per image would remove.

``--regions POLICY`` scores a policy's depth at starts of one protocol (level, halfway between the
layers, a random bearing) drawn in the training quarter and in the unseen region: how much worse the
depth is on terrain the dataset never showed, apart from the pose.

``--samples POLICY DATASET`` scores a policy's depth on a collected dataset's samples (the poses of
expert paths) by their height above the terrain: whether the depth's scale follows the height.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
os.environ.setdefault("MUJOCO_GL", "egl")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 128, 224], help="image sizes (square)")
    parser.add_argument("--pairs", type=int, default=20, help="evaluation pairs (Table 1: 20)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the pairs (Table 1: 0)")
    parser.add_argument("--anatomy", metavar="POLICY", help="split a policy's (.onnx or .pt) depth error instead")
    parser.add_argument("--regions", metavar="POLICY", help="a policy's depth in the training quarter and outside it")
    parser.add_argument("--samples", nargs=2, metavar=("POLICY", "DATASET"),
                        help="a policy's depth on a dataset's samples, by height above the terrain")
    args = parser.parse_args()
    if args.samples:
        by_height(*args.samples)
        return
    if args.anatomy:
        anatomy(args.anatomy, args.pairs, args.seed)
        return
    if args.regions:
        regions(args.regions, args.pairs, args.seed)
        return
    from scipy.ndimage import uniform_filter

    from models.config import PRESETS
    from models.evaluation.metrics import depth_metrics
    from models.evaluation.runs import sample_pairs
    from models.policy.processing import log_depth
    from terrains import default_terrain
    from terrains.camera import quaternion_from_euler
    from terrains.rendering import TerrainRenderer

    emap, lite = default_terrain(), PRESETS["lite"]
    scale = lite.data.log_depth_scale
    pairs = sample_pairs(emap, args.pairs, args.seed, expert=lite.expert)
    print("| image | terrain pixels | mean depth (m) | one-pixel blur: error (m) | AbsRel | δ<1.25 |\n"
          "| --- | ---: | ---: | ---: | ---: | ---: |")
    for size in args.sizes:
        camera = replace(lite.camera, width=size, height=size)
        rows, share, mean_depth = [], [], []
        with TerrainRenderer(emap, camera) as renderer:
            for pair in pairs:
                yaw = float(np.arctan2(pair.goal[1] - pair.start[1], pair.goal[0] - pair.start[0]))
                depth = renderer.render(pair.start, quaternion_from_euler(0.0, 0.0, yaw)).depth_m
                blurred = uniform_filter(log_depth(depth, scale), size=3, mode="nearest")
                rows.append(depth_metrics(blurred, depth, log_depth_scale=scale, max_depth_m=camera.max_depth_m))
                terrain = depth < camera.max_depth_m * (1 - 1e-6)
                share.append(terrain.mean())
                mean_depth.append(depth[terrain].mean())
        error, abs_rel, delta = (np.nanmean([getattr(r, f) for r in rows]) for f in ("error_m", "abs_rel", "delta_1_25"))
        print(f"| {size} x {size} | {np.mean(share):.0%} | {np.mean(mean_depth):.1f} | {error:.2f} | "
              f"{abs_rel:.3f} | {delta:.3f} |")


def terrain_pixels(predicted_m: np.ndarray, truth_m: np.ndarray, max_depth_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Prediction (clipped to the far plane) and truth on the pixels that see terrain, as metrics.depth_metrics."""
    truth = truth_m.astype(np.float64)
    terrain = truth < max_depth_m * (1 - 1e-6)
    return np.minimum(predicted_m.astype(np.float64), max_depth_m)[terrain], truth[terrain]


def anatomy(policy_path: str, n_pairs: int, seed: int) -> None:
    """A policy's depth error at the evaluation starts, by distance from the skyline and by depth."""
    from scipy.ndimage import distance_transform_edt

    from models.evaluation.runs import sample_pairs
    from models.policy.inference import PolicyPlanner
    from terrains import default_terrain
    from terrains.rendering import TerrainRenderer

    emap, policy = default_terrain(), PolicyPlanner.load(policy_path)
    camera = policy.config.camera
    rel, err, skyline, depth, log_mean, log_sq, median_rel = [], [], [], [], [], [], []
    with TerrainRenderer(emap, camera) as renderer:
        for pair in sample_pairs(emap, n_pairs, seed, expert=policy.config.expert):
            _, plan, images = policy.plan_to_goal(renderer, pair.start, pair.goal)
            truth = images.depth_m.astype(np.float64)
            pred = np.minimum(plan.depth_m.astype(np.float64), camera.max_depth_m)
            terrain = truth < camera.max_depth_m * (1 - 1e-6)
            rel.append((np.abs(pred - truth) / truth)[terrain])
            err.append(np.abs(pred - truth)[terrain])
            skyline.append(distance_transform_edt(terrain)[terrain])  # pixels to the nearest sky pixel
            depth.append(truth[terrain])
            log_error = np.log(pred[terrain]) - np.log(truth[terrain])
            log_mean.append(log_error.mean())
            log_sq.append((log_error ** 2).mean())
            scaled = np.minimum(pred[terrain] * np.median(truth[terrain]) / np.median(pred[terrain]),
                                camera.max_depth_m)
            median_rel.append((np.abs(scaled - truth[terrain]) / truth[terrain]).mean())
    r, e, d, z = (np.concatenate(a) for a in (rel, err, skyline, depth))
    print(f"{policy_path}, {n_pairs} starts (seed {seed}), {r.size} terrain pixels: AbsRel {r.mean():.3f}, "
          f"error {e.mean():.1f} m\n")
    shift, total = np.asarray(log_mean), np.asarray(log_sq)
    print(f"per image (mean over {shift.size}): log-depth RMS {np.sqrt(total).mean():.3f}; its scale, the image's "
          f"mean log error, {np.abs(shift).mean():.3f} in size and {shift.mean():+.3f} signed; its shape, the "
          f"scale-invariant RMS, {np.sqrt(total - shift ** 2).mean():.3f}. The scale is "
          f"{(shift ** 2).sum() / total.sum():.3f} of the squared error; AbsRel after median scaling "
          f"{np.mean(median_rel):.3f}\n")
    # bins are [lo, hi): the distance is Euclidean (a diagonal neighbour of the sky is 1.41 px away)
    for title, values, edges in (("pixels from the skyline", d, (1, 2, 3, 5, 9, 17, np.inf)),
                                 ("true depth (m)", z, (0, 25, 50, 100, 200, 400, np.inf))):
        print(f"| {title}, at least - under | share of pixels | AbsRel | share of AbsRel | error (m) | share of error |\n"
              "| --- | ---: | ---: | ---: | ---: | ---: |")
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            m = (values >= lo) & (values < hi)
            if m.any():
                print(f"| {lo:g}-{hi:g} | {m.mean():.3f} | {r[m].mean():.3f} | {r[m].sum() / r.sum():.3f} | "
                      f"{e[m].mean():.1f} | {e[m].sum() / e.sum():.3f} |")
        print()


def regions(policy_path: str, n_starts: int, seed: int) -> None:
    """A policy's depth at level starts in the training quarter and in the unseen region."""
    from models.policy.inference import PolicyPlanner
    from terrains import default_terrain
    from terrains.camera import quaternion_from_euler
    from terrains.layers import ElevationLayers
    from terrains.regions import TerrainSplit
    from terrains.rendering import TerrainRenderer

    emap, policy = default_terrain(), PolicyPlanner.load(policy_path)
    camera, expert = policy.config.camera, policy.config.expert
    layers = ElevationLayers.build(emap, expert.min_clearance_m, expert.max_clearance_m, expert.clearance_mode)
    split, rng = TerrainSplit.of(emap, margin_m=10.0), np.random.default_rng(seed)
    print(f"{policy_path}, {n_starts} level starts a region (seed {seed})\n\n"
          "| region | AbsRel | mean log-depth error (scale) | error (m) |\n| --- | ---: | ---: | ---: |")
    with TerrainRenderer(emap, camera) as renderer:
        for name, region in (("training quarter", split.train), ("unseen", split.unseen)):
            rel, shift, err = [], [], []
            for x, y in region.sample(rng, n_starts):
                z = 0.5 * (float(layers.lower.elevation(x, y)) + float(layers.upper.elevation(x, y)))
                yaw = rng.uniform(-np.pi, np.pi)
                position, quaternion = np.array([x, y, z]), quaternion_from_euler(0.0, 0.0, yaw)
                images = renderer.render(position, quaternion)
                plan = policy.plan(images, position, quaternion, 75.0 * np.array([np.cos(yaw), np.sin(yaw), 0.0]))
                pred, truth = terrain_pixels(plan.depth_m, images.depth_m, camera.max_depth_m)
                rel.append((np.abs(pred - truth) / truth).mean())
                shift.append((np.log(pred) - np.log(truth)).mean())
                err.append(np.abs(pred - truth).mean())
            print(f"| {name} | {np.mean(rel):.3f} | {np.mean(shift):+.3f} | {np.mean(err):.1f} |")


def by_height(policy_path: str, dataset_path: str) -> None:
    """A policy's depth on every sample of a dataset, by the sample's height above the terrain."""
    from models.data.storage import DatasetReader
    from models.policy.inference import PolicyPlanner
    from terrains.rendering import CameraImages

    policy, data = PolicyPlanner.load(policy_path), DatasetReader(dataset_path)
    camera = policy.config.camera
    height, rel, shift = [], [], []
    for k in range(len(data.files)):
        arrays = data.trajectory(k)
        for i in range(len(arrays["depth_m"])):
            images = CameraImages(arrays["rgb_forward"][i], arrays["rgb_tilted"][i], arrays["depth_m"][i])
            # the depth branch reads the two images alone: the heading given does not change it
            plan = policy.plan(images, arrays["position"][i], arrays["quaternion_wxyz"][i], np.array([1.0, 0.0, 0.0]))
            pred, truth = terrain_pixels(plan.depth_m, images.depth_m, camera.max_depth_m)
            if not truth.size:
                continue
            rel.append((np.abs(pred - truth) / truth).mean())
            shift.append((np.log(pred) - np.log(truth)).mean())
            x, y, z = arrays["position"][i]
            height.append(z - float(data.terrain.elevation(x, y)))
    h, r, m = np.asarray(height), np.asarray(rel), np.asarray(shift)
    print(f"{policy_path} on {dataset_path}: {h.size} samples, {h.mean():.1f} m above the terrain on average; "
          f"AbsRel {r.mean():.3f}, mean log-depth error {m.mean():+.3f}\n\n"
          "| height above the terrain (m) | share of samples | AbsRel | mean log-depth error (scale) |\n"
          "| --- | ---: | ---: | ---: |")
    for lo, hi in ((0, 4), (4, 7), (7, 10), (10, 14), (14, np.inf)):
        sel = (h >= lo) & (h < hi)
        if sel.any():
            print(f"| {lo:g}-{hi:g} | {sel.mean():.2f} | {r[sel].mean():.3f} | {m[sel].mean():+.3f} |")


if __name__ == "__main__":
    main()
