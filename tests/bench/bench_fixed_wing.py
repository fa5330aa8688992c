"""The fixed-wing expert at true scale: seeded 2-6 km pairs, a 30 s budget each, the independent check.

    .venv/bin/python tests/bench/bench_fixed_wing.py                       # 20 pairs, 30 s each (about 11 min)
    .venv/bin/python tests/bench/bench_fixed_wing.py --terrain runs/jacksboro_true.tif
    .venv/bin/python tests/bench/bench_fixed_wing.py --pairs 5 --budget-s 10 --json runs/fw.json

Without ``--terrain`` the map is a generated stand-in for the Jacksboro DEM at true size: 30 km x
30 km on a 30 m grid, 840 m of relief, hills up to 6 km long (``terrains.generate_terrain(seed,
30000, 840, 30, feature_m=6000)``: mean slope 12.9 degrees, the DEM's is 13.3 at its 3 arc-second
grid). Pairs: start uniform at least ``--edge-m`` inside the map, goal 2-6 km away in a uniform
direction, both mid-band with yaw toward the goal (seed ``--seed``). Each pair is planned once with
``--budget-s`` (RRT* uses all of it, improving its path) and its answer checked again here with
``models.expert.verify_path`` (the expert's contract: inside the map, between the layers, within the
turn radius, climb and descent limits).

The baseline of the same run, to read the figures against the machine's load: the paper vehicle's
expert on the default terrain, 5 seeded 50-100 m pairs, a fixed 3000 RRT* iterations each, before
and after; the report gives both runs' iterations per second beside the fixed-wing's.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from models.evaluation.reproduce import COUNTRY  # noqa: E402

STAND_IN = {"seed": 7, **COUNTRY}
"""The generated stand-in for the true-size Jacksboro DEM: the country the fixed-wing's policies train
on (``noe reproduce --vehicle``), at a seed none trains on."""
BASELINE_ITERATIONS = 3000


def seeded_pairs(size_m: tuple[float, float], n: int, seed: int, distance_m: tuple[float, float],
                 edge_m: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` (start, goal) xy pairs ``distance_m`` apart, both at least ``edge_m`` inside the map."""
    rng = np.random.default_rng(seed)
    lo, hi = np.full(2, edge_m), np.asarray(size_m) - edge_m
    pairs: list[tuple[np.ndarray, np.ndarray]] = []
    while len(pairs) < n:
        a = rng.uniform(lo, hi)
        angle, dist = rng.uniform(0, 2 * math.pi), rng.uniform(*distance_m)
        b = a + dist * np.array([math.cos(angle), math.sin(angle)])
        if np.all(b >= lo) and np.all(b <= hi):
            pairs.append((a, b))
    return pairs


def plan_pairs(planner, pairs, budget_s: float) -> list[dict]:  # noqa: ANN001
    """Plan each pair; check each answer independently."""
    from models.expert.verification import verify_path
    from models.path import Waypoint

    rows = []
    for k, (a, b) in enumerate(pairs):
        t0 = time.perf_counter()
        path = planner.plan(Waypoint(*a), Waypoint(*b), time_s=budget_s, seed=k)
        wall = time.perf_counter() - t0
        row = {"pair": k, "distance_m": float(np.hypot(*(b - a))), "wall_s": wall,
               "first_solution_s": path.extras.get("first_solution_s"), "iterations": path.extras.get("iterations"),
               "reason": path.reason, "expert_feasible": path.feasible}
        if len(path.positions) > 1:
            check = verify_path(path.positions, planner.emap, planner.config, planner.layers)
            metrics = path.metrics(planner.emap)
            row.update(checked_ok=check.ok, checked_safe=check.safe, length_m=metrics.length_m,
                       mean_agl_m=float(np.mean(path.positions[:, 2] - planner.emap.elevation(*path.positions[:, :2].T))),
                       min_clearance_m=check.min_clearance_m, max_climb_rad=check.max_climb_rad,
                       max_descent_rad=check.max_descent_rad, min_turn_radius_m=1 / max(check.max_curvature_per_m, 1e-12))
        else:
            row.update(checked_ok=False, checked_safe=False)
        rows.append(row)
        print(f"  pair {k}: {row['distance_m']:.0f} m, feasible {row['checked_ok']}, first solution "
              f"{_s(row['first_solution_s'])}, {row['iterations']} iterations {path.reason}", flush=True)
    return rows


def baseline() -> dict:
    """The paper vehicle's expert, fixed iterations on the default terrain: iterations per second now."""
    from models.expert.planner import ExpertPlanner
    from models.path import Waypoint
    from terrains import default_terrain

    planner = ExpertPlanner(default_terrain())
    pairs = seeded_pairs(planner.emap.size_m, 5, 0, (50.0, 100.0), 30.0)
    t0 = time.perf_counter()
    done = 0
    for k, (a, b) in enumerate(pairs):
        path = planner.plan(Waypoint(*a), Waypoint(*b), time_s=600.0, seed=k, iterations=BASELINE_ITERATIONS)
        done += path.extras["iterations"]
    elapsed = time.perf_counter() - t0
    return {"iterations": done, "seconds": elapsed, "iterations_per_s": done / elapsed}


def _s(value: float | None) -> str:
    return "none" if value is None else f"{value:.2f} s"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--terrain", type=Path, default=None, help="terrain file (default: the generated stand-in)")
    parser.add_argument("--vehicle", default="fixed-wing", help="vehicle profile: a built-in name or a .toml file")
    parser.add_argument("--pairs", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0, help="seed of the pairs")
    parser.add_argument("--budget-s", type=float, default=30.0, help="expert budget per pair")
    parser.add_argument("--min-distance-m", type=float, default=2000.0)
    parser.add_argument("--max-distance-m", type=float, default=6000.0)
    parser.add_argument("--edge-m", type=float, default=1500.0, help="starts and goals keep this far from the edge")
    parser.add_argument("--json", type=Path, default=None, help="also write every figure here")
    args = parser.parse_args()

    from models.config import ExpertConfig
    from models.expert.planner import ExpertPlanner
    from models.vehicle import expert_config_for, load_vehicle
    from terrains import generate_terrain, load_terrain

    profile = load_vehicle(args.vehicle)
    config = expert_config_for(profile, ExpertConfig(time_budget_s=args.budget_s))
    before = baseline()
    print(f"baseline (paper expert, default terrain): {before['iterations_per_s']:.0f} iterations/s", flush=True)
    t0 = time.perf_counter()
    emap = generate_terrain(**STAND_IN) if args.terrain is None else load_terrain(args.terrain)
    planner = ExpertPlanner(emap, config)
    setup_s = time.perf_counter() - t0
    pairs = seeded_pairs(emap.size_m, args.pairs, args.seed, (args.min_distance_m, args.max_distance_m), args.edge_m)
    rows = plan_pairs(planner, pairs, args.budget_s)
    after = baseline()
    load = os.getloadavg()
    firsts = [r["first_solution_s"] for r in rows if r["first_solution_s"] is not None]
    feasible = sum(r["checked_ok"] for r in rows)
    iterations = sum(r["iterations"] or 0 for r in rows) / sum(r["wall_s"] for r in rows)
    summary = {
        "vehicle": profile.name, "terrain": str(args.terrain or STAND_IN), "size_m": list(emap.size_m),
        "resolution_m": emap.resolution_m, "pairs": len(rows), "budget_s": args.budget_s,
        "feasible_by_check": feasible, "safe_by_check": sum(r["checked_safe"] for r in rows),
        "first_solution_median_s": statistics.median(firsts) if firsts else None,
        "first_solution_max_s": max(firsts) if firsts else None,
        "length_ratio_median": statistics.median(r["length_m"] / r["distance_m"] for r in rows if "length_m" in r)
        if any("length_m" in r for r in rows) else None,
        "mean_agl_m": statistics.mean(r["mean_agl_m"] for r in rows if "mean_agl_m" in r)
        if any("mean_agl_m" in r for r in rows) else None,
        "fixed_wing_iterations_per_s": iterations, "baseline_before": before, "baseline_after": after,
        "setup_s": setup_s, "load_average": load, "config": config.__dict__, "rows": rows,
    }
    print(f"\n{profile.name} on {emap.size_m[0] / 1000:g} km x {emap.size_m[1] / 1000:g} km at {emap.resolution_m:g} m, "
          f"{len(rows)} pairs {args.min_distance_m / 1000:g}-{args.max_distance_m / 1000:g} km, {args.budget_s:g} s each")
    print(f"  feasible by the independent check: {feasible}/{len(rows)} (safe: {summary['safe_by_check']})")
    print(f"  first solution: median {_s(summary['first_solution_median_s'])}, max {_s(summary['first_solution_max_s'])}")
    if summary["length_ratio_median"] is not None:
        print(f"  length / straight line: median {summary['length_ratio_median']:.2f}; mean height above the terrain "
              f"{summary['mean_agl_m']:.1f} m")
    print(f"  RRT* iterations/s: fixed-wing {iterations:.0f}; paper baseline {before['iterations_per_s']:.0f} before, "
          f"{after['iterations_per_s']:.0f} after; layers and map {setup_s:.1f} s")
    print(f"  load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores")
    if args.json is not None:
        args.json.write_text(json.dumps(summary, indent=1) + "\n")


if __name__ == "__main__":
    main()
