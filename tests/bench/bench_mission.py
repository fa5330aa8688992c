"""Expert paths on the true-size Jacksboro DEM exported as missions: how many legs leave the band.

    .venv/bin/python tests/bench/bench_mission.py [--paths 20] [--time-s 15] [--margin-m 200]

Imports matplotlib's Jacksboro sample at its true size (EPSG:32616, 74.6 m spacing), plans ``--paths``
seeded expert paths (the paper vehicle: 3 m turn radius, band 5-15 m; start and goal 400-1200 m
apart, at least 2 km inside the map, RRT* sampling within ``--margin-m`` of their box), turns each
into a mission and counts the legs that leave the band three ways: the legs as reduced, and the legs
read back from the WPL file (pymavlink's loader; lon/lat rounded to 1e-6 degree) and from the QGC
.plan (JSON doubles), mapped back to the map through pyproj and checked densely by ``verify_path``.
Prints one line per path and a summary; the load average at the start and the end.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import matplotlib
import numpy as np

JACKSBORO = Path(matplotlib.get_data_path()) / "sample_data" / "jacksboro_fault_dem.npz"
LEG_KINDS = ("outside the map", "under the terrain", "outside the elevation layers")


def legs_outside(points: np.ndarray, emap, config, layers) -> int:
    """How many straight legs between ``points`` break the band (checked one by one)."""
    from models.expert.verification import verify_path

    bad = 0
    for a, b in zip(points[:-1], points[1:], strict=True):
        failures = verify_path(np.stack([a, b]), emap, config, layers).failures
        bad += any(f.kind in LEG_KINDS for f in failures)
    return bad


def read_wpl(text: str, emap, ground0: float) -> np.ndarray:
    from pymavlink import mavwp

    with tempfile.NamedTemporaryFile("w", suffix=".waypoints", delete=False) as f:
        f.write(text)
    loader = mavwp.MAVWPLoader()
    loader.load(f.name)
    os.unlink(f.name)
    items = [loader.wp(i) for i in range(1, loader.count())]
    x, y = emap.geo.from_lonlat([w.y for w in items], [w.x for w in items])
    return np.column_stack([x, y, [w.z for w in items]])


def read_qgc(text: str, emap) -> np.ndarray:
    items = json.loads(text)["mission"]["items"]
    x, y = emap.geo.from_lonlat([i["params"][5] for i in items], [i["params"][4] for i in items])
    return np.column_stack([x, y, [i["params"][6] for i in items]])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--paths", type=int, default=20)
    parser.add_argument("--time-s", type=float, default=15.0)
    parser.add_argument("--margin-m", type=float, default=200.0)
    args = parser.parse_args()
    print(f"load average at the start: {os.getloadavg()}", flush=True)

    from models.config import ExpertConfig
    from models.expert.planner import ExpertPlanner
    from models.mission import build_mission, qgc_plan, wpl_text
    from models.path import Waypoint
    from terrains import ElevationLayers, import_dem

    emap = import_dem(JACKSBORO)
    config = ExpertConfig(time_budget_s=args.time_s, search_margin_m=args.margin_m)
    layers = ElevationLayers.build(emap, config.min_clearance_m, config.max_clearance_m, config.clearance_mode)
    planner = ExpertPlanner(emap, config)
    rng = np.random.default_rng(0)
    sx, sy = emap.size_m
    totals = {"planned": 0, "missions": 0, "legs": 0, "reduced": 0, "wpl": 0, "qgc": 0}
    for seed in range(args.paths):
        start = rng.uniform([2000.0, 2000.0], [sx - 2000.0, sy - 2000.0])
        heading, apart = rng.uniform(0.0, 2 * np.pi), rng.uniform(400.0, 1200.0)
        goal = start + apart * np.array([np.cos(heading), np.sin(heading)])
        path = planner.plan(Waypoint(*start), Waypoint(*goal), seed=seed)
        if not path.feasible:
            print(f"path {seed:2d}: {apart:6.0f} m apart, no path: {path.reason}", flush=True)
            continue
        totals["planned"] += 1
        doc = path.to_json(emap)
        t = time.perf_counter()
        mission = build_mission(doc, emap, "amsl", config)
        reduce_s = time.perf_counter() - t
        ground0 = float(emap.elevation(*mission.positions[0, :2]))
        counts = {"reduced": legs_outside(mission.positions, emap, config, layers),
                  "wpl": legs_outside(read_wpl(wpl_text(mission), emap, ground0), emap, config, layers),
                  "qgc": legs_outside(read_qgc(qgc_plan(mission), emap), emap, config, layers)}
        legs = len(mission.positions) - 1
        totals["missions"] += 1
        totals["legs"] += legs
        for k, v in counts.items():
            totals[k] += v
        print(f"path {seed:2d}: {apart:6.0f} m apart, {doc['length_m']:7.1f} m, {len(path.positions):5d} samples -> "
              f"{legs:3d} legs in {reduce_s:.2f} s; legs out of the band: reduced {counts['reduced']}, "
              f"WPL {counts['wpl']}, QGC {counts['qgc']}", flush=True)
    print(f"\n{totals['planned']} of {args.paths} paths planned ({args.time_s:g} s budget, search margin "
          f"{args.margin_m:g} m), {totals['missions']} missions, {totals['legs']} legs; legs outside the band: "
          f"as reduced {totals['reduced']}, read back from WPL {totals['wpl']}, from QGC {totals['qgc']}")
    print(f"load average at the end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
