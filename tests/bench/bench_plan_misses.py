"""Where a policy's one-shot plans go under the terrain, and how far its terrain estimate was off there.

    .venv/bin/python tests/bench/bench_plan_misses.py --terrain runs/jacksboro.tif --policy runs/study/steep4/ours.pt
    .venv/bin/python tests/bench/bench_plan_misses.py --policy models/checkpoints/ours.pt --pairs 100 --seed 1

Plans each evaluation pair as ``noe evaluate`` does (one plan from the start, the lowest-cost mode;
``sample_pairs``, ``PolicyPlanner.plan_to_goal``) and prints, per pair, the lowest clearance along the
path (sampled as ``models.path.path_metrics`` does, so "under" is the evaluation's collision) and the arc length where it occurs, and, at the chosen mode's waypoints,
the elevation head's error (predicted minus true terrain elevation: negative is a terrain guessed too
low) and the waypoints' height above the true terrain. The summary compares the pairs that go under
the terrain with the rest: whether a collision comes from flying low or from misjudging the ground.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
os.environ.setdefault("MUJOCO_GL", "egl")

from models.policy import network  # noqa: E402,F401  torchvision before any GL context


def main() -> None:
    from models.evaluation.runs import sample_pairs
    from models.path import DENSE_STEP_M
    from models.policy.inference import PolicyPlanner
    from terrains import default_terrain, load_terrain
    from terrains.polyline import arc_length, densify
    from terrains.rendering import TerrainRenderer

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--policy", type=Path, required=True, help="checkpoint (.pt) or .onnx")
    parser.add_argument("--terrain", type=Path, help="terrain file (default: the embedded default terrain)")
    parser.add_argument("--pairs", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    emap = default_terrain() if args.terrain is None else load_terrain(args.terrain)
    policy = PolicyPlanner.load(args.policy)
    renderer = TerrainRenderer(emap, policy.config.camera)
    print("| pair | lowest clearance (m) | at arc length (m) | elevation head error, mean (m) | "
          "mean abs (m) | waypoints above terrain (m) |\n| ---: | ---: | ---: | ---: | ---: | ---: |")
    rows = []
    for pair in sample_pairs(emap, args.pairs, args.seed):
        path, plan, _ = policy.plan_to_goal(renderer, pair.start, pair.goal)
        dense = densify(path.positions, min(DENSE_STEP_M, 0.25 * emap.resolution_m))  # as path_metrics samples
        t = arc_length(dense)
        clearance = dense[:, 2] - np.asarray(emap.elevation(dense[:, 0], dense[:, 1]))
        true = np.asarray(emap.elevation(plan.waypoints[:, 0], plan.waypoints[:, 1]))
        error = plan.elevations[plan.chosen] - true
        k = int(np.argmin(clearance))
        rows.append((clearance[k], error.mean(), np.abs(error).mean(), (plan.waypoints[:, 2] - true).mean()))
        print(f"| {pair.index} | {clearance[k]:.2f} | {t[k]:.1f} | {error.mean():.2f} | {np.abs(error).mean():.2f} "
              f"| {rows[-1][3]:.2f} |")
    r = np.array(rows)
    under = r[:, 0] <= 0.0
    for name, rows_of in (("under the terrain", under), ("clear of it", ~under)):
        if rows_of.any():
            print(f"\n{name}: {rows_of.sum()} pairs; elevation head error {r[rows_of, 1].mean():+.2f} m "
                  f"(mean abs {r[rows_of, 2].mean():.2f}), waypoints {r[rows_of, 3].mean():.2f} m above the terrain")


if __name__ == "__main__":
    main()
