"""Study: the map guard's lift against ours' height when ours aims higher (issue 39's lift target).

    .venv/bin/python tests/bench/study_aim_shift.py                          # shipped ours, 0..2.5 m
    .venv/bin/python tests/bench/study_aim_shift.py --shift 0,0.5,1 --guards map,onboard
    .venv/bin/python tests/bench/study_aim_shift.py --ours dz4=runs/study/dz4/ours.pt --shift 0

The map guard lifts a plan into the expert's band, whose floor is 5 m of clearance; ours is trained
to aim 2.5 m over the highest ground within 3 m, under that floor, so the guard lifts it
(``mean_height_added_m``, the lift). Raising every mode's waypoints by a constant before the guard
is a pure shift of the aim at the policy's own error spread: the frontier it traces, lift against
height above the terrain in the closed loop, is what a policy trained to aim higher must beat to
lower the lift for less height. Each row flies ``noe evaluate``'s Table-1 pairs (20 pairs 50-100 m
apart, seed 0, the embedded terrain) with the server's receding-horizon rollout
(``models.evaluation.runs.run_closed_loop``); the onboard guard flies each checkpoint's pair
calibration (``models.flight.calibration_beside``). Prints a markdown table.
"""

from __future__ import annotations

import argparse
import os
from dataclasses import replace
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

import models.policy.network  # noqa: E402, F401  (torch before any GL context)
from models.evaluation.exposure_study import OBSERVERS_PER_PAIR  # noqa: E402
from models.evaluation.results import summarise_closed_loop  # noqa: E402
from models.evaluation.runs import pair_margin_m, run_closed_loop, sample_pairs  # noqa: E402
from models.flight import calibration_beside  # noqa: E402
from models.policy.inference import PolicyPlan, PolicyPlanner  # noqa: E402
from server.service import SHIPPED_CHECKPOINTS  # noqa: E402
from terrains import default_terrain  # noqa: E402
from terrains.rendering import TerrainRenderer  # noqa: E402


class AimShifted(PolicyPlanner):
    """A policy whose every mode's waypoints fly ``shift_m`` higher than it planned them."""

    def __init__(self, policy: PolicyPlanner, shift_m: float) -> None:
        super().__init__(policy.network, policy.config, policy.method, policy.source, policy.backend,
                         policy.loaded_from)
        self.shift_m = shift_m

    def plan(self, *args: Any, **kwargs: Any) -> PolicyPlan:
        plan = super().plan(*args, **kwargs)
        modes = plan.modes.copy()
        modes[..., 2] += self.shift_m
        return replace(plan, modes=modes, waypoints=modes[plan.chosen])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--ours", action="append", default=None, metavar="NAME=PATH",
                        help="a checkpoint to fly (repeatable); default the shipped ours")
    parser.add_argument("--shift", default="0,0.5,0.75,1,1.5,2,2.5", help="metres, comma-separated")
    parser.add_argument("--guards", default="map")
    args = parser.parse_args()
    named = dict(s.split("=", 1) for s in args.ours) if args.ours else {"shipped": str(SHIPPED_CHECKPOINTS / "ours.onnx")}
    shifts = [float(s) for s in args.shift.split(",")]
    emap = default_terrain()
    print("| ours | guard | shift (m) | above the terrain (m) | lift (m) | collision-free | reached goal |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: |")
    for name, path in named.items():
        policy = PolicyPlanner.load(path)
        expert = policy.config.expert
        pairs = sample_pairs(emap, 20, 0, expert=expert, min_distance_m=50.0, max_distance_m=100.0,
                             margin_m=pair_margin_m(None), observers=OBSERVERS_PER_PAIR)
        with TerrainRenderer(emap, policy.config.camera) as renderer:
            for guard in args.guards.split(","):
                for shift in shifts:
                    results = run_closed_loop("ours", AimShifted(policy, shift), renderer, emap, pairs, expert,
                                              guard, calibration=calibration_beside(Path(path)))
                    row = summarise_closed_loop(results)
                    print(f"| {name} | {guard} | {shift:+.2f} | {row['avg_height_above_terrain_m']:.2f} "
                          f"| {row['mean_height_added_m']:.2f} | {row['collision_free']} / 20 "
                          f"| {row['reached_goal']} / 20 |", flush=True)


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
