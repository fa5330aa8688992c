"""The paper's policies at kilometre scale, through their own scale-down in reverse: guarded rollouts
of the shipped BC and ours for ``paper-x22`` (the paper's vehicle at the fixed-wing's turn radius).

    .venv/bin/python tests/bench/bench_scaled_rollouts.py --terrain jacksboro.tif --json runs/x22-dem.json
    .venv/bin/python tests/bench/bench_scaled_rollouts.py --json runs/x22-standin.json   # the generated stand-in
    .venv/bin/python tests/bench/bench_scaled_rollouts.py --pairs 3 --budget-s 5 --timed 2   # a quick look
    .venv/bin/python tests/bench/bench_scaled_rollouts.py --vehicle fixed-wing --checkpoints runs/fw   # its own pair
    .venv/bin/python tests/bench/bench_scaled_rollouts.py ... --onboard-calibration cal.json   # its own margin

The vehicle is every length of the policies' training world (``paper``) times k, the angles the
same (``models.vehicle.world_scale``); ``--checkpoints`` takes another pair, such as the fixed-wing's
own from ``noe reproduce --vehicle fixed-wing`` (its world: the fixed-wing divided by 22.2); without ``--terrain`` the map is bench_fixed_wing.py's
generated stand-in for the Jacksboro DEM at true size (seed 7, which no policy was trained on).
On ``--pairs`` seeded pairs 2-6 km apart (bench_fixed_wing.py's, both mid-band), at true size:

- the expert for the vehicle, ``--budget-s`` each, checked again by ``models.expert.verify_path``;
- each policy with the map and the onboard guard, every step planned in the paper's world on the
  terrain divided by k (``models.vehicle.scaled_terrain``: render, policy, guard, flyable curves,
  commits) and multiplied back (``models.flight.scaled.scaled_result``), then checked again at true
  size against the vehicle's own limits: collision-free (above the terrain everywhere on a dense
  resampling, on the map), at the goal, its dynamically infeasible segments (climb, descent, turn
  radius: ``models.evaluation.metrics``) and its mean height above the terrain (ours against BC).

Timing, on one core (one onnxruntime thread, llvmpipe's ``LP_NUM_THREADS=1``): ``--timed`` map-guarded
rollouts of ours exactly 5 km apart, the wall time of each, and as the baseline of the same run the
paper vehicle's 300 m map-guarded rollout on the default terrain (bench_rollout.py's length), before
and after.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("LP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402
from bench_fixed_wing import STAND_IN, seeded_pairs  # noqa: E402

CHECKPOINTS = Path(__file__).resolve().parents[2] / "models" / "checkpoints"
GUARDS = ("map", "onboard")
BASELINE_PAIRS = 5
TIMED_M = 5000.0


def mid_band(layers, xy: np.ndarray) -> np.ndarray:  # noqa: ANN001
    return np.append(xy, float(layers.middle(xy[0], xy[1])))


def judged(positions: np.ndarray, emap, expert, layers) -> dict:  # noqa: ANN001
    """A path at true size, by the independent check and the evaluation's metrics."""
    from models.evaluation.metrics import dynamic_infeasible_share
    from models.expert.verification import verify_path
    from terrains.polyline import segment_lengths

    if len(positions) < 2:
        return {"collision_free": False, "safe": False, "ok": False, "infeasible_segments": None, "mean_agl_m": None}
    check = verify_path(positions, emap, expert, layers)
    segments = int((segment_lengths(positions) > 1e-9).sum())
    share = dynamic_infeasible_share(positions, expert.turn_radius_m, expert.max_climb_rad, expert.descent_limit_rad)
    agl = positions[:, 2] - np.asarray(emap.elevation(positions[:, 0], positions[:, 1]))
    return {"collision_free": bool(check.inside_map and check.min_clearance_m > 0), "safe": check.safe, "ok": check.ok,
            "within_limits": check.within_limits, "between_layers": check.between_layers,
            "min_clearance_m": check.min_clearance_m, "infeasible_segments": round(share * segments),
            "mean_agl_m": float(agl.mean())}


def expert_rows(emap, layers, config, pairs, budget_s: float) -> list[dict]:  # noqa: ANN001
    from models.expert.planner import ExpertPlanner
    from models.path import Waypoint

    planner = ExpertPlanner(emap, config)
    rows = []
    for i, (a, b) in enumerate(pairs):
        t0 = time.perf_counter()
        path = planner.plan(Waypoint(*a), Waypoint(*b), time_s=budget_s, seed=i)
        row = {"pair": i, "wall_s": time.perf_counter() - t0, "reason": path.reason,
               "first_solution_s": path.extras.get("first_solution_s"),
               **judged(path.positions, emap, config, layers)}
        row["at_goal"] = bool(path.feasible)
        rows.append(row)
        print(f"  expert pair {i}: safe {row['safe']}, first solution {row['first_solution_s']}", flush=True)
    return rows


class Frame:
    """The policies' world scaled by 1/k over one true-size terrain, with a renderer of its own."""

    def __init__(self, emap, k: float, policies: dict, calibration=None) -> None:  # noqa: ANN001
        from models.vehicle import scaled_terrain
        from terrains import ElevationLayers
        from terrains.rendering import TerrainRenderer

        self.k, self.policies, self.calibration = k, policies, calibration
        self.config = next(iter(policies.values())).config
        world = self.config.expert
        self.emap = scaled_terrain(emap, k)
        self.layers = ElevationLayers.build(self.emap, world.min_clearance_m, world.max_clearance_m,
                                            world.clearance_mode)
        self.renderer = TerrainRenderer(self.emap, self.config.camera)

    def rollout(self, name: str, guard: str, start: np.ndarray, goal: np.ndarray):  # noqa: ANN201
        """One rollout in the frame from the true start to the true goal, in true metres, and its wall time."""
        from models.flight import Rollout
        from models.flight.scaled import scaled_result

        policy = self.policies[name]
        rollout = Rollout(lambda p, g: (*policy.plan_to_goal(self.renderer, p, g), 0.0), self.emap,
                          self.config.expert, guard=guard, layers=self.layers,
                          fov_deg=self.config.camera.fov_deg, name=name, calibration=self.calibration)
        t0 = time.perf_counter()
        result = rollout.run(start / self.k, goal / self.k)
        return scaled_result(result, self.k), time.perf_counter() - t0

    def close(self) -> None:
        self.renderer.close()


def policy_rows(frame: Frame, emap, layers, vehicle, pairs) -> dict[str, list[dict]]:  # noqa: ANN001
    rows: dict[str, list[dict]] = {}
    for name in frame.policies:
        for guard in GUARDS:
            key = f"{name} {guard}"
            for i, (a, b) in enumerate(pairs):
                result, wall = frame.rollout(name, guard, a, b)
                row = {"pair": i, "wall_s": wall, "plans": result.plans, "at_goal": result.reached_goal,
                       "reason": result.path.reason, **judged(result.path.positions, emap, vehicle, layers)}
                rows.setdefault(key, []).append(row)
            done = rows[key]
            print(f"  {key}: collision-free {sum(r['collision_free'] for r in done)}/{len(done)}, at goal "
                  f"{sum(r['at_goal'] for r in done)}/{len(done)}", flush=True)
    return rows


def timed(frame: Frame, emap, layers, n: int, seed: int) -> list[float]:  # noqa: ANN001
    """Wall seconds of ``n`` map-guarded rollouts of ours exactly :data:`TIMED_M` apart."""
    pairs = seeded_pairs(emap.size_m, n, seed + 1000, (TIMED_M, TIMED_M), 1500.0)
    return [frame.rollout("ours", "map", mid_band(layers, a), mid_band(layers, b))[1] for a, b in pairs]


def baseline(policies: dict) -> list[float]:
    """The paper vehicle's 300 m map-guarded rollout of the shipped ours on the default terrain: wall seconds each."""
    from terrains import default_terrain

    emap = default_terrain()
    frame = Frame(emap, 1.0, {"ours": policies["ours"]})
    try:
        pairs = seeded_pairs(emap.size_m, BASELINE_PAIRS, 0, (300.0, 300.0), 60.0)
        return [frame.rollout("ours", "map", mid_band(frame.layers, a), mid_band(frame.layers, b))[1] for a, b in pairs]
    finally:
        frame.close()


def checkpoint(directory: Path, name: str) -> Path:
    """``name``'s file in ``directory``: its ONNX export where there is one (as served), else the checkpoint."""
    onnx = directory / f"{name}.onnx"
    return onnx if onnx.is_file() else directory / f"{name}.pt"


def summary(rows: list[dict]) -> dict:
    agl = [r["mean_agl_m"] for r in rows if r["mean_agl_m"] is not None]
    return {"pairs": len(rows), "collision_free": sum(r["collision_free"] for r in rows),
            "safe": sum(r["safe"] for r in rows), "ok": sum(r["ok"] for r in rows),
            "at_goal": sum(r["at_goal"] for r in rows),
            "infeasible_segments": sum(r["infeasible_segments"] or 0 for r in rows),
            "mean_agl_m": statistics.mean(agl) if agl else None,
            "wall_p50_s": statistics.median(r["wall_s"] for r in rows)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--terrain", type=Path, default=None, help="terrain file (default: the generated stand-in)")
    parser.add_argument("--vehicle", default="paper-x22", help="the policies' world scaled: a name or a .toml file")
    parser.add_argument("--checkpoints", type=Path, default=CHECKPOINTS,
                        help="directory of bc and ours (.onnx, else .pt; default: the shipped pair)")
    parser.add_argument("--pairs", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0, help="seed of the pairs")
    parser.add_argument("--budget-s", type=float, default=30.0, help="expert budget per pair")
    parser.add_argument("--no-expert", action="store_true",
                        help="policies only (the expert's rows do not depend on them: for a new pair on the same pairs)")
    parser.add_argument("--timed", type=int, default=10, help="5 km rollouts timed (0: none)")
    parser.add_argument("--json", type=Path, default=None, help="also write every figure here")
    parser.add_argument("--onboard-calibration", type=Path, default=None, metavar="FILE",
                        help="the onboard guard's error model and margin (default: the pair's own, else the shipped one)")
    args = parser.parse_args()

    import models.policy.network  # noqa: F401  (torch before any GL context)
    from models.config import ExpertConfig
    from models.flight import OnboardCalibration, calibration_beside
    from models.policy.inference import PolicyPlanner
    from models.vehicle import expert_config_for, load_vehicle, training_world, world_scale
    from terrains import ElevationLayers, Refusal, generate_terrain, load_terrain

    policies = {name: PolicyPlanner.load(checkpoint(args.checkpoints, name), threads=1) for name in ("bc", "ours")}
    shipped = {"ours": PolicyPlanner.load(CHECKPOINTS / "ours.onnx", threads=1)}  # the timing baseline's
    profile = load_vehicle(args.vehicle)
    k = world_scale(training_world(policies["ours"].config), profile)
    if isinstance(k, Refusal):
        parser.error(k.reason)
    vehicle = expert_config_for(profile, ExpertConfig(time_budget_s=args.budget_s))
    before = baseline(shipped) if args.timed else []
    emap = generate_terrain(**STAND_IN) if args.terrain is None else load_terrain(args.terrain)
    layers = ElevationLayers.build(emap, vehicle.min_clearance_m, vehicle.max_clearance_m, vehicle.clearance_mode)
    pairs = [(mid_band(layers, a), mid_band(layers, b))
             for a, b in seeded_pairs(emap.size_m, args.pairs, args.seed, (2000.0, 6000.0), 1500.0)]
    print(f"{profile.name} (x{k:.4g}) on {emap.size_m[0] / 1000:g} x {emap.size_m[1] / 1000:g} km at "
          f"{emap.resolution_m:g} m, {len(pairs)} pairs 2-6 km", flush=True)
    experts = {} if args.no_expert else {"expert": expert_rows(emap, layers, vehicle, pairs, args.budget_s)}
    calibration = (calibration_beside(checkpoint(args.checkpoints, "ours")) if args.onboard_calibration is None
                   else OnboardCalibration.load(args.onboard_calibration))
    frame = Frame(emap, k, policies, calibration)
    try:
        rows = {**experts, **policy_rows(frame, emap, layers, vehicle, pairs)}
        five_km = timed(frame, emap, layers, args.timed, args.seed)
    finally:
        frame.close()
    after = baseline(shipped) if args.timed else []
    load = os.getloadavg()
    table = {key: summary(value) for key, value in rows.items()}
    lower = {guard: 100.0 * (1.0 - table[f"ours {guard}"]["mean_agl_m"] / table[f"bc {guard}"]["mean_agl_m"])
             for guard in GUARDS}
    document = {"vehicle": profile.name, "scale": k, "terrain": str(args.terrain or STAND_IN),
                "size_m": list(emap.size_m), "resolution_m": emap.resolution_m, "budget_s": args.budget_s,
                "onboard_calibration": calibration.source,
                "table": table, "ours_lower_pct": lower, "five_km_wall_s": five_km,
                "baseline_300m_wall_s": {"before": before, "after": after}, "load_average": load, "rows": rows}
    print(f"\n{'planner':<14} {'collision-free':>14} {'safe':>6} {'in band':>8} {'at goal':>8} {'infeasible':>10} "
          f"{'above terrain':>14} {'p50 wall':>9}")
    for key, row in table.items():
        agl = "-" if row["mean_agl_m"] is None else f"{row['mean_agl_m']:.1f} m"
        print(f"{key:<14} {row['collision_free']:>8}/{row['pairs']:<5} {row['safe']:>6} {row['ok']:>8} {row['at_goal']:>8} "
              f"{row['infeasible_segments']:>10} {agl:>14} {row['wall_p50_s']:>8.2f}s")
    for guard, share in lower.items():
        print(f"ours flies {share:.1f} % lower above the terrain than bc with the {guard} guard")
    if five_km:
        print(f"5 km map-guarded rollout of ours, one core: p50 {statistics.median(five_km):.2f} s, max "
              f"{max(five_km):.2f} s ({len(five_km)}); baseline 300 m on the default terrain p50 "
              f"{statistics.median(before):.2f} s before, {statistics.median(after):.2f} s after")
    print(f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores")
    if args.json is not None:
        from models.path import json_safe

        args.json.write_text(json.dumps(json_safe(document), indent=1) + "\n")


if __name__ == "__main__":
    main()
