"""Closed-loop flights under wind: gatekeeper commits against commit-then-check, same flights, same run.

    python tests/bench/bench_gatekeeper.py --pairs 100            # 500 flights each way on the default terrain
    python tests/bench/bench_gatekeeper.py --pairs 4 --speed      # a quick look, and the real-time factor

Each seeded pair (50-100 m, the unseen part of the map, ``models.evaluation.runs.sample_pairs``) is flown
by the expert (its path planned once) and by each policy with the map and the onboard guard: five flights.
Every flight draws its wind from its own seed: a mean of 0-30 % of the airspeed from any bearing and
gusts of 0-10 %, and pose noise of ``--pose-noise-m``. The same flights run twice, with the gatekeeper and
with the baseline (a stretch flown when its own check passes; a hold at the turn radius, unverified,
when none does). The table counts terrain strikes, near misses (time under half the band's floor), time
with no verified backup, flights left holding on an unverified circle, flights at the goal, cross-track
error and height above the terrain, and how much lower ours flies than BC with each guard; ``--out``
writes it as JSON too.

    python tests/bench/bench_gatekeeper.py --terrain jacksboro.tif --vehicle paper-x22 --pairs 50

``--vehicle``: a vehicle that is the policies' training world (the paper's) with every length times k
flies at true size with its own limits — the expert, the vehicle model, the wind (its share of the
vehicle's airspeed), the checks, the tube and the backup loiters — while each policy step is planned
in the paper's world, on the terrain divided by k, and multiplied back (``models.flight.scaled``); the
pairs are the default's times k (50 k - 100 k apart, 10 k inside the unseen part).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402
from tqdm import tqdm  # noqa: E402

from models.config import PRESETS  # noqa: E402
from models.evaluation.runs import run_expert, sample_pairs  # noqa: E402
from models.flight import Rollout  # noqa: E402
from models.flight.closed_loop import (  # noqa: E402
    ClosedLoop,
    FlightReport,
    FlightSettings,
    expert_stretch_m,
    flight_summary,
    path_headings,
    path_proposer,
    planning_limits,
    tube_layer,
)
from models.flight.fixed_wing import Wind  # noqa: E402
from models.flight.scaled import flight_proposer, frame_limits, unscaled  # noqa: E402
from models.path import json_safe  # noqa: E402
from models.policy.inference import PolicyPlanner  # noqa: E402
from models.vehicle import expert_config_for, load_vehicle, scaled_terrain, training_world, world_scale  # noqa: E402
from terrains import ElevationLayers, Refusal  # noqa: E402
from terrains.io import default_terrain, load_terrain  # noqa: E402
from terrains.rendering import TerrainRenderer  # noqa: E402

CHECKPOINTS = Path(__file__).resolve().parents[2] / "models" / "checkpoints"


def flight_wind(seed: int, airspeed: float, max_share: float = 0.3, max_gust_share: float = 0.1) -> Wind:
    rng = np.random.default_rng([seed, 7])
    speed, bearing = rng.uniform(0.0, max_share) * airspeed, rng.uniform(-math.pi, math.pi)
    return Wind(speed * math.cos(bearing), speed * math.sin(bearing), rng.uniform(0.0, max_gust_share) * airspeed,
                seed=seed)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--terrain", type=Path, help="terrain file (default: the embedded one)")
    parser.add_argument("--vehicle", help="vehicle profile, the paper's scaled (name or .toml; default: paper)")
    parser.add_argument("--pairs", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--expert-time-s", type=float, default=5.0)
    parser.add_argument("--pose-noise-m", type=float, default=0.2, help="pose noise, in the paper's metres (times k)")
    parser.add_argument("--speed", action="store_true", help="also time one flight's simulation alone")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()

    emap = load_terrain(args.terrain) if args.terrain else default_terrain()
    policies = {name: PolicyPlanner.load(CHECKPOINTS / f"{name}.onnx") for name in ("bc", "ours")}
    world = policies["ours"].config
    profile = load_vehicle(args.vehicle) if args.vehicle else training_world(world)
    k = world_scale(training_world(world), profile)
    if isinstance(k, Refusal):
        parser.error(k.reason)
    expert = expert_config_for(profile, PRESETS["lite"].expert)  # the paper's own: exactly the lite preset's
    layers = ElevationLayers.build(emap, expert.min_clearance_m, expert.max_clearance_m, expert.clearance_mode)
    tube = tube_layer(emap, expert)
    frame = scaled_terrain(emap, k) if not unscaled(k) else emap
    frame_layers = layers if frame is emap else ElevationLayers.build(
        frame, world.expert.min_clearance_m, world.expert.max_clearance_m, world.expert.clearance_mode)
    pairs = sample_pairs(emap, args.pairs, args.seed, min_distance_m=50.0 * k, max_distance_m=100.0 * k,
                         margin_m=10.0 * k, expert=expert)
    print(f"{profile.name} (x{k:.4g}): planning the expert on {len(pairs)} pairs ({args.expert_time_s:g} s each)...",
          file=sys.stderr)
    expert_paths = [r.path for r in run_expert(emap, pairs, expert, time_s=args.expert_time_s, seed=args.seed)]
    camera = policies["ours"].config.camera
    rows: dict[tuple[str, bool], list[FlightReport]] = {}
    t0 = time.perf_counter()
    with TerrainRenderer(frame, camera) as renderer:
        def plan_at(name: str):
            return lambda p, g: (*policies[name].plan_to_goal(renderer, p, g), 0.0)

        planners = [("expert", None)] + [(name, guard) for name in policies for guard in ("map", "onboard")]
        bar = tqdm(total=2 * len(pairs) * len(planners), desc="flights", file=sys.stderr)
        for pair in pairs:
            for planner, guard in planners:
                seed = 10 * pair.index + planners.index((planner, guard))
                wind = flight_wind(pair.index, expert.cruise_speed_mps)
                yaw = math.atan2(pair.goal[1] - pair.start[1], pair.goal[0] - pair.start[0])
                for gatekeeper in (True, False):
                    settings = FlightSettings(wind=wind, pose_noise_m=args.pose_noise_m * k, noise_seed=seed,
                                              gatekeeper=gatekeeper)
                    loop = ClosedLoop(emap, layers, expert, settings, tube=tube)
                    if planner == "expert":
                        path = expert_paths[pair.index]
                        if not path.feasible:
                            bar.update()
                            continue
                        propose = path_proposer(path.positions, emap, layers, expert, wind,
                                                expert_stretch_m(expert, 30.0))
                        start_yaw = float(path_headings(path.positions)[0])
                    else:
                        limits = planning_limits(expert, wind)
                        rollout = Rollout(plan_at(planner), frame, limits if unscaled(k) else
                                          frame_limits(world.expert, limits, k), guard=guard, layers=frame_layers,
                                          fov_deg=camera.fov_deg, name=planner)
                        propose = flight_proposer(rollout, pair.start, pair.goal, k, emap, layers, expert)
                        start_yaw = yaw
                    report = loop.fly(pair.start, start_yaw, propose)
                    rows.setdefault((f"{planner} {guard or ''}".strip(), gatekeeper), []).append(report)
                    bar.update()
        bar.close()
    flights_s = time.perf_counter() - t0
    for (name, gk), reports in rows.items():
        for r in reports:
            if not r.reached_goal:
                print(f"{name} ({'gatekeeper' if gk else 'baseline'}): {r.reason}", file=sys.stderr)
    summary: dict[str, Any] = {f"{name} ({'gatekeeper' if gk else 'baseline'})": flight_summary(reports)
                               for (name, gk), reports in sorted(rows.items(), key=lambda kv: (not kv[0][1], kv[0][0]))}
    show(summary, len(pairs))
    lower = ours_lower(summary)
    for key, share in lower.items():
        print(f"ours flies {share:.1f} % lower above the terrain than bc, {key}", file=sys.stderr)
    load = os.getloadavg()
    print(f"{profile.name} x{k:.4g}, {emap.size_m[0]:g} x {emap.size_m[1]:g} m at {emap.resolution_m:g} m; "
          f"flights {flights_s:.0f} s; load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}", file=sys.stderr)
    document: dict[str, Any] = {"vehicle": profile.name, "scale": k, "terrain": str(args.terrain or "default"),
                                "pairs": len(pairs), "flights_s": flights_s, "load_average": load,
                                "ours_lower_pct": lower, "planners": summary}
    if args.speed:
        document["real_time_factor"] = real_time_factor(emap, layers, expert, expert_paths)
        print(f"simulation alone: {document['real_time_factor']:.0f}x real time on one core", file=sys.stderr)
    if args.out:
        args.out.write_text(json.dumps(json_safe(document), indent=2) + "\n")
    return 0


def ours_lower(summary: dict[str, dict[str, Any]]) -> dict[str, float]:
    """How much lower above the terrain ours flies than BC, in per cent, per guard and way of committing."""
    lower = {}
    for key, row in summary.items():
        if key.startswith("ours "):
            bc = summary.get("bc " + key[len("ours "):])
            if bc is not None and bc["mean_agl_m"] > 0:
                lower[key[len("ours "):]] = 100.0 * (1.0 - row["mean_agl_m"] / bc["mean_agl_m"])
    return lower


def show(summary: dict[str, dict[str, float]], pairs: int) -> None:
    table = Table(title=f"closed-loop flights, {pairs} pairs, wind 0-30 % of airspeed with 0-10 % gusts")
    columns = list(next(iter(summary.values())))
    table.add_column("planner")
    for c in columns:
        table.add_column(c.replace("_", " "), justify="right")
    for name, row in summary.items():
        table.add_row(name, *(f"{row[c]:.2f}" if isinstance(row[c], float) else str(row[c]) for c in columns))
    Console(stderr=True, width=220).print(table)


def real_time_factor(emap, layers, expert, paths) -> float:
    """Simulated seconds per wall second of one expert flight (the model, the checks, no planning)."""
    path = next(p for p in paths if p.feasible)
    wind = Wind(0.2 * expert.cruise_speed_mps, 0.1 * expert.cruise_speed_mps, 0.06 * expert.cruise_speed_mps)
    loop = ClosedLoop(emap, layers, expert, FlightSettings(wind=wind))
    t0 = time.process_time()
    report = loop.fly(path.positions[0], float(path_headings(path.positions)[0]),
                      path_proposer(path.positions, emap, layers, expert, wind, expert_stretch_m(expert, 30.0)))
    return report.time_s / max(time.process_time() - t0, 1e-9)


if __name__ == "__main__":
    sys.exit(main())
