"""Calibrate the onboard guard: the predicted terrain's errors against the true map, by range and by view.

    .venv/bin/python tests/bench/calibrate_onboard.py --terrain default --terrain runs/terrain7.tif \\
        --terrain runs/jacksboro.tif --pairs 40 --records runs/onboard-records.npz --confidence 0.75 \\
        --out models/flight/onboard_calibration.json

Flies the shipped checkpoints (``--policy``; default bc and ours) closed loop with the map and the
onboard guards on seeded pairs (``--pairs`` per terrain, ``--seed``, 50-100 m apart in each
terrain's unseen part, as ``noe evaluate`` draws them) and keeps every plan: the pose, the
predicted depth, the modes and their predicted elevations (``--records`` keeps them in a file, and
reads them from it when it exists). Then, against the true map:

1. every view's measurement of a cell (:class:`models.flight.PredictedTerrain`: the mean of its
   back-projected depth pixels in the cell, or its elevation head under a waypoint) minus the true
   elevation there, by source and range, per terrain, and by view (the camera's height above the
   true ground); the error model (bias and standard deviation by range) is fitted on the first
   terrain only (the training terrain's unseen part), the others are held out;
2. the flights replayed through the fused estimate with that model: how often the true ground at
   each point of the stretch flown to the next plan (30 m under the map guard, 10 m under the onboard
   guard: ``RolloutConfig``) lies under the onboard guard's ground (the highest ``estimate +
   k sigma`` within a cell), by
   range, per terrain; ``k_sigma`` is the smallest k that reaches ``--confidence`` on the first
   terrain, and the held-out terrains say what it is worth elsewhere.

Prints the tables (markdown) and writes the calibration ``--out`` (``models.flight.calibration``).

A pair trained in a vehicle's world scaled down (``noe reproduce --vehicle``) flies that vehicle
through its world's frame, and its guard reads its predictions there: with ``--vehicle NAME`` every
terrain, given at true size, is divided by the policies' scale k first (``models.vehicle.scaled_terrain``),
so that the table is in the frame's metres, as the guard uses it. Ship it beside the pair
(``models/checkpoints/<vehicle>/onboard_calibration.json``: :func:`models.flight.calibration_beside`)::

    noe terrain generate --seed 21 --size-m 30000 --relief-m 840 --resolution-m 30 --feature-m 6000 --out runs/country21.tif
    .venv/bin/python tests/bench/calibrate_onboard.py --vehicle fixed-wing --terrain runs/country21.tif \
        --terrain runs/country7.tif --terrain runs/jacksboro_true.tif --pairs 40 --execute-m 30 \
        --policy bc=models/checkpoints/fixed-wing/bc.onnx --policy ours=models/checkpoints/fixed-wing/ours.onnx \
        --confidence 0.9 --out models/checkpoints/fixed-wing/onboard_calibration.json
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
os.environ.setdefault("MUJOCO_GL", "egl")

from models.policy import network  # noqa: E402,F401  torchvision before any GL context

EDGES = (0.0, 10.0, 20.0, 30.0, 45.0, 60.0, 80.0, 100.0, 125.0, 150.0)
"""Range bins of the error model, metres."""
HEIGHTS = (0.0, 6.0, 9.0, 12.0, np.inf)
"""Bins of the camera's height above the true ground, metres (the 'by view' table)."""
KS = np.round(np.arange(0.0, 4.01, 0.05), 2)
"""Margins tried, in fused standard deviations."""
SOURCES = ("depth", "elevation")


def collect(terrain: str, emap, policies: dict[str, Path], pairs: int, seed: int,  # noqa: ANN001
            execute_m: float) -> dict[str, np.ndarray]:
    """Every plan of the closed loops flown on one terrain (``emap``, named ``terrain``), per policy and
    guard, in flight order; the onboard guard's with steps of ``execute_m`` (and the shipped margin)."""
    from dataclasses import replace

    from models.evaluation.runs import policy_plan_at, sample_pairs
    from models.flight import Rollout
    from models.flight.calibration import shipped_calibration
    from models.policy.inference import PolicyPlanner
    from terrains.rendering import TerrainRenderer

    recorder = Recorder()
    for name, path in policies.items():
        policy = PolicyPlanner.load(path)
        with TerrainRenderer(emap, policy.config.camera) as renderer:
            recorder.plan_at = policy_plan_at(policy, renderer)
            for guard in ("map", "onboard"):
                rollout = Rollout(recorder, emap, policy.config.expert, guard=guard,
                                  fov_deg=policy.config.camera.fov_deg, name=name,
                                  calibration=replace(shipped_calibration(), execute_m=execute_m))
                for pair in sample_pairs(emap, pairs, seed, expert=policy.config.expert):
                    rollout.run(pair.start, pair.goal)
                    recorder.flight += 1
        print(f"  {terrain}: {name} flown, {len(recorder.rows['flight'])} plans", file=sys.stderr)
    return {k: np.asarray(v) for k, v in recorder.rows.items()}


class Recorder:
    """A rollout's ``plan_at`` that keeps every plan it makes, numbered by flight."""

    def __init__(self) -> None:
        self.plan_at: Callable | None = None
        self.flight = 0
        self.rows: dict[str, list] = {k: [] for k in ("flight", "position", "yaw", "depth", "modes", "elevations")}

    def __call__(self, position: np.ndarray, goal: np.ndarray) -> tuple:
        assert self.plan_at is not None
        out = self.plan_at(position, goal)
        plan = out[1]
        for key, value in (("flight", self.flight), ("position", np.asarray(position, dtype=np.float64)),
                           ("yaw", np.arctan2(goal[1] - position[1], goal[0] - position[0])),
                           ("depth", plan.depth_m.astype(np.float32)), ("modes", plan.modes),
                           ("elevations", plan.elevations)):
            self.rows[key].append(value)
        return out


def load(terrain: str, scale: float = 1.0):
    """The terrain ``default`` or a file, divided by ``scale`` (the policies' frame)."""
    from models.vehicle import scaled_terrain
    from terrains import default_terrain, load_terrain

    emap = default_terrain() if terrain == "default" else load_terrain(terrain)
    return emap if scale == 1.0 else scaled_terrain(emap, scale)


def view_errors(emap, records: dict[str, np.ndarray], fov_deg: float) -> dict[str, dict[str, np.ndarray]]:
    """Per source: each view's measurement of each cell (the mean of its points there, as
    :class:`models.flight.PredictedTerrain` takes it) minus the true elevation under the same
    points, its range, and the camera's height above the true ground."""
    from models.flight.predicted_terrain import depth_points, elevation_points

    out: dict[str, dict[str, list]] = {s: {"error": [], "range": [], "height": []} for s in SOURCES}
    for k in range(len(records["flight"])):
        position, yaw = records["position"][k], float(records["yaw"][k])
        height = position[2] - float(emap.elevation(position[0], position[1]))
        views = (depth_points(records["depth"][k], position, yaw, fov_deg),
                 elevation_points(records["modes"][k][..., :2], records["elevations"][k], position))
        for source, (points, range_m) in zip(SOURCES, views, strict=True):
            error, mean_range = cell_errors(emap, points, range_m)
            out[source]["error"].append(error)
            out[source]["range"].append(mean_range)
            out[source]["height"].append(np.full(len(error), height))
    return {s: {key: np.concatenate(v) for key, v in d.items()} for s, d in out.items()}


def cell_errors(emap, points: np.ndarray, range_m: np.ndarray, cell_m: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Per cell of one view: mean predicted minus mean true elevation under its points, and mean range."""
    inside = np.asarray(emap.contains(points[:, 0], points[:, 1]), dtype=bool)
    points, range_m = points[inside], range_m[inside]
    truth = np.asarray(emap.elevation(points[:, 0], points[:, 1]), dtype=np.float64)
    i, j = (np.floor(points[:, a] / cell_m).astype(np.int64) for a in (1, 0))
    _, index = np.unique(i * (1 << 32) + j, return_inverse=True)
    count = np.bincount(index)
    return np.bincount(index, points[:, 2] - truth) / count, np.bincount(index, range_m) / count


def fit(errors: dict[str, np.ndarray]):
    """Bias and standard deviation by range bin, knots at each bin's mean range."""
    from models.flight.calibration import ErrorModel

    r, e = errors["range"], errors["error"]
    knots, bias, sigma = [], [], []
    for lo, hi in zip(EDGES[:-1], EDGES[1:], strict=True):
        inside = (r >= lo) & (r < hi)
        if inside.sum() >= 20:
            knots.append(float(r[inside].mean()))
            bias.append(float(e[inside].mean()))
            sigma.append(float(e[inside].std()))
    return ErrorModel(tuple(knots), tuple(bias), tuple(sigma))


def replay(emap, records: dict[str, np.ndarray], calibration, fov_deg: float) -> dict[str, np.ndarray]:
    """Each flight's plans fused in order; after each, the points of the straight stretch to the next
    plan's pose with a prediction: their range, and whether the guard's ground there covers the true
    ground, for every k of :data:`KS`; and the share of points with none (between waypoints
    the guard keeps to the waypoints' floors there)."""
    from models.flight import PredictedTerrain

    ranges, covered, unknown = [], [], 0
    flights = records["flight"]
    memory = None
    for k in range(len(flights)):
        if k == 0 or flights[k] != flights[k - 1]:
            memory = PredictedTerrain(emap.size_m, calibration=calibration)
        assert memory is not None
        position, yaw = records["position"][k], float(records["yaw"][k])
        memory.add_depth(records["depth"][k], position, yaw, fov_deg)
        memory.add_elevations(records["modes"][k][..., :2], records["elevations"][k], position)
        if k + 1 == len(flights) or flights[k + 1] != flights[k]:
            continue
        step = records["position"][k + 1][:2] - position[:2]
        length = float(np.hypot(*step))
        t = np.arange(0.0, length, 1.0) / max(length, 1e-9)
        xy = position[:2] + t[:, None] * step
        truth = np.asarray(emap.elevation(xy[:, 0], xy[:, 1]), dtype=np.float64)
        ground = np.stack([memory.upper(xy, float(kk)) for kk in KS], axis=1)
        known = np.isfinite(ground[:, 0])
        unknown += int((~known).sum())
        ranges.append(t[known] * length)
        covered.append(truth[known, None] <= ground[known])
    return {"range": np.concatenate(ranges), "covered": np.concatenate(covered),
            "unknown": np.array(unknown / (unknown + sum(len(r) for r in ranges)))}


def main() -> None:
    from models.flight.calibration import OnboardCalibration
    from models.policy.inference import PolicyPlanner

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--terrain", action="append", required=True,
                        help="terrain file, or 'default' (repeatable; the first is calibrated on, the rest held out)")
    parser.add_argument("--policy", action="append", metavar="NAME=CKPT",
                        help="policies flown (default: the shipped bc and ours)")
    parser.add_argument("--pairs", type=int, default=60, help="pairs per terrain, flown per policy and guard")
    parser.add_argument("--seed", type=int, default=11, help="seed of the pairs (not the evaluation's 0 and 1)")
    parser.add_argument("--confidence", type=float, default=0.8,
                        help="share of the stretches flown between plans whose true ground the guard's ground must cover")
    parser.add_argument("--execute-m", type=float, default=10.0,
                        help="arc length the onboard guard's flights fly of each plan, written into the table "
                             "(default 10, the paper pair's; the fixed-wing pair's 30)")
    parser.add_argument("--records", type=Path, help="npz of the flown plans: read if it exists, else written")
    parser.add_argument("--out", type=Path, help="calibration JSON to write")
    parser.add_argument("--vehicle", default=None,
                        help="the vehicle the policies fly through their world's frame (terrains at its true size)")
    args = parser.parse_args()
    shipped = Path(__file__).resolve().parents[2] / "models" / "checkpoints"
    specs = args.policy or [f"bc={shipped / 'bc.onnx'}", f"ours={shipped / 'ours.onnx'}"]
    policies = {s.split("=", 1)[0]: Path(s.split("=", 1)[1]) for s in specs}
    config = PolicyPlanner.load(next(iter(policies.values()))).config
    fov_deg, scale = config.camera.fov_deg, frame_scale(config, args.vehicle)
    emaps = {t: load(t, scale) for t in args.terrain}  # each read once, in the policies' frame
    records = flown(args, policies, emaps)
    load_start = os.getloadavg()[0]

    errors = {t: view_errors(emaps[t], records[t], fov_deg) for t in args.terrain}
    first = args.terrain[0]
    models = {s: fit(errors[first][s]) for s in SOURCES}
    print_errors(errors, models)
    draft = OnboardCalibration(models["depth"], models["elevation"], 0.0, args.confidence)
    coverage = {t: replay(emaps[t], records[t], draft, fov_deg) for t in args.terrain}
    share = coverage[first]["covered"].mean(axis=0)
    k = float(KS[np.argmax(share >= args.confidence)]) if (share >= args.confidence).any() else float(KS[-1])
    print_coverage(coverage, k, args.confidence)
    command = "tests/bench/calibrate_onboard.py " + shlex.join(sys.argv[1:])
    source = (f"{', '.join(policies)} flown with the map and onboard guards on {args.pairs} pairs (seed "
              f"{args.seed}) per terrain; fitted on {first}, held out: {', '.join(args.terrain[1:]) or 'none'}; "
              f"made by: {command}")
    calibration = OnboardCalibration(models["depth"], models["elevation"], k, args.confidence, source, args.execute_m)
    if args.out is not None:
        import json

        args.out.write_text(json.dumps(calibration.to_json(), indent=1) + "\n")
        print(f"\nwrote {args.out}", file=sys.stderr)
    print(f"\nload average {load_start:.1f} (2 cores)")


def frame_scale(config, vehicle: str | None) -> float:  # noqa: ANN001
    """k of the policies' world for ``vehicle`` (1 without one); a vehicle that is no scaled copy of it stops here."""
    from models.vehicle import load_vehicle, training_world, world_scale
    from terrains import Refusal

    if vehicle is None:
        return 1.0
    k = world_scale(training_world(config), load_vehicle(vehicle))
    if isinstance(k, Refusal):
        raise SystemExit(f"calibrate_onboard.py: {k.reason}")
    return k


def flown(args: argparse.Namespace, policies: dict[str, Path], emaps: dict) -> dict[str, dict[str, np.ndarray]]:
    """The plans of every terrain, from ``--records`` or flown now (and then kept there)."""
    from models.flight.calibration import LEGACY_EXECUTE_M

    key = {t: f"t{i}" for i, t in enumerate(args.terrain)}
    if args.records is not None and args.records.is_file():
        with np.load(args.records) as f:
            step = float(f["execute_m"]) if "execute_m" in f.files else LEGACY_EXECUTE_M
            if step != args.execute_m:
                raise SystemExit(f"{args.records} was flown with {step:g} m onboard steps, not --execute-m {args.execute_m:g}")
            return {t: {k.split("/", 1)[1]: f[k] for k in f.files if k.split("/", 1)[0] == key[t]}
                    for t in args.terrain}
    records = {t: collect(t, emaps[t], policies, args.pairs, args.seed, args.execute_m) for t in args.terrain}
    if args.records is not None:
        arrays: dict[str, Any] = {f"{key[t]}/{k}": v for t, r in records.items() for k, v in r.items()}
        np.savez_compressed(args.records, execute_m=np.asarray(args.execute_m), **arrays)
    return records


def print_errors(errors: dict[str, dict[str, dict[str, np.ndarray]]], models: dict) -> None:
    for source in SOURCES:
        print(f"\n### {source}: one view's cell minus the true elevation, bias / sd (m) by range\n")
        print("| range (m) | " + " | ".join(errors) + " | fitted bias / sigma |")
        print("| --- |" + " ---: |" * (len(errors) + 1))
        m = models[source]
        for lo, hi in zip(EDGES[:-1], EDGES[1:], strict=True):
            cells = []
            for e in errors.values():
                inside = (e[source]["range"] >= lo) & (e[source]["range"] < hi)
                x = e[source]["error"][inside]
                cells.append(f"{x.mean():+.2f} / {x.std():.2f} (n {len(x)})" if len(x) >= 20 else "–")
            b, s = m.at(np.array([(lo + hi) / 2]))
            print(f"| {lo:.0f}-{hi:.0f} | " + " | ".join(cells) + f" | {b[0]:+.2f} / {s[0]:.2f} |")
        print(f"\n{source} by view (camera height above the true ground), bias / sd (m), all ranges:\n")
        print("| height (m) | " + " | ".join(errors) + " |")
        print("| --- |" + " ---: |" * len(errors))
        for lo, hi in zip(HEIGHTS[:-1], HEIGHTS[1:], strict=True):
            cells = []
            for e in errors.values():
                inside = (e[source]["height"] >= lo) & (e[source]["height"] < hi)
                x = e[source]["error"][inside]
                cells.append(f"{x.mean():+.2f} / {x.std():.2f} (n {len(x)})" if len(x) >= 20 else "–")
            print(f"| {lo:.0f}-{hi:.0f} | " + " | ".join(cells) + " |")


def print_coverage(coverage: dict[str, dict[str, np.ndarray]], k: float, confidence: float) -> None:
    column = int(np.argmin(np.abs(KS - k)))
    first = next(iter(coverage.values()))["covered"].mean(axis=0)
    reach = ", ".join(f"{p:.0%}: {KS[np.argmax(first >= p)]:.2f}" for p in (0.6, 0.7, 0.8, 0.9, 0.95) if (first >= p).any())
    print(f"\n### the guard's ground (the highest estimate + k sigma within a cell) over the true ground, on the stretches to the next plan\n\n"
          f"k = {k:.2f} reaches {confidence:.0%} on the first terrain (k by confidence there: {reach}). "
          "Points with no prediction (left out): " + ", ".join(f"{v['unknown']:.1%}" for v in coverage.values())
          + ".\n")
    print("| k | " + " | ".join(coverage) + " |")
    print("| --- |" + " ---: |" * len(coverage))
    for kk in (0.0, 0.5, 1.0, k, 1.5, 2.0, 3.0):
        c = int(np.argmin(np.abs(KS - kk)))
        print(f"| {kk:.2f} | " + " | ".join(f"{v['covered'][:, c].mean():.3f}" for v in coverage.values()) + " |")
    print(f"\nat k = {k:.2f}, by range from the plan's pose:\n")
    print("| range (m) | " + " | ".join(coverage) + " |")
    print("| --- |" + " ---: |" * len(coverage))
    for lo, hi in ((0, 10), (10, 20), (20, 35)):
        cells = []
        for v in coverage.values():
            inside = (v["range"] >= lo) & (v["range"] < hi)
            cells.append(f"{v['covered'][inside, column].mean():.3f}")
        print(f"| {lo}-{hi} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
