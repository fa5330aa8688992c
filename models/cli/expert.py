"""``noe expert``: one expert plan (OMPL RRT* over a Dubins airplane) written as ``path.json``.

    noe expert --terrain T.tif --start 100,120 --goal 180,160 --out path.json
    noe expert --terrain T.tif --start 100,120,25,0.5 --goal 180,160 --time-s 10 --seed 3 --out path.json
    noe expert --terrain T.tif --start 100,120 --goal 180,160 --observers "150,300;60,200,5" --out path.json
    noe expert --terrain big.tif --start 4000,5000 --goal 8000,7500 --vehicle fixed-wing --time-s 30 --out path.json

A start or goal is ``X,Y`` (z halfway between the elevation layers, yaw toward the goal) or
``X,Y,Z[,YAW]``. ``--observers`` (``X,Y[,HEIGHT[,RANGE]]`` separated by ``;``, height 2 m above the
ground by default) adds the exposure term ``gamma * exposed length`` to the NOE cost
(``--exposure-weight``, default the configuration's gamma) and ``"exposure"`` to path.json.
``--vehicle NAME|FILE.toml`` plans for another aircraft (``models.vehicle``: its limits, band and the
search lengths scaled to it; default ``paper``).
Exit status: 0 with a feasible path; 1 when the expert finds none within its budget
(``path.json`` is still written, with ``"feasible": false`` and the ``reason``); 2 on bad input,
including what is known before planning: a start or goal outside the map, under the terrain or
outside the elevation layers, or start and goal on one spot (one line, no budget spent).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from terrains.atomic import atomic_write_bytes
from terrains.errors import NoeError, Refusal

from ..config import ALGORITHMS, ExpertConfig


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("expert", help="plan one path with the OMPL expert (RRT*, NOE cost)",
                              description="Plan from start to goal with the privileged expert and write path.json.")
    p.add_argument("--terrain", required=True, type=Path, help="terrain file (.tif, .npy, .npz)")
    p.add_argument("--start", required=True, help="X,Y or X,Y,Z[,YAW] in metres and radians")
    p.add_argument("--goal", required=True, help="X,Y or X,Y,Z[,YAW] in metres and radians")
    p.add_argument("--time-s", type=float, default=45.0, help="planning budget in seconds (default 45)")
    p.add_argument("--seed", type=int, default=0, help="OMPL sampling seed (default 0)")
    p.add_argument("--algorithm", choices=ALGORITHMS, default="rrtstar",
                   help="RRT* (default, optimises the NOE cost) or RRT-Connect (first solution only)")
    p.add_argument("--observers", default=None, metavar="X,Y[,H[,R]];...",
                   help="observers on the ground to hide from (eye H m above the ground, default 2; range R m)")
    p.add_argument("--exposure-weight", type=float, default=None, metavar="GAMMA",
                   help="cost per metre of path an observer sees (default: the configuration's, 15)")
    add_vehicle_argument(p)
    p.add_argument("--out", required=True, type=Path, help="output path.json")
    p.set_defaults(func=run_expert)


def add_vehicle_argument(parser: argparse.ArgumentParser, default: str = "the configuration's, paper") -> None:
    """``--vehicle NAME|FILE.toml``, for every command whose expert limits follow a vehicle profile."""
    parser.add_argument("--vehicle", default=None, metavar="NAME|FILE.toml",
                        help="vehicle profile: paper, fixed-wing, paper-x22 or a profile .toml file (docs/vehicles.md; "
                             f"default: {default})")


def vehicle_config(spec: str | None, base: ExpertConfig) -> ExpertConfig:
    """``base`` for the vehicle ``--vehicle`` names (``base`` itself when it names none)."""
    from ..vehicle import expert_config_for, load_vehicle

    return base if spec is None else expert_config_for(load_vehicle(spec), base)


def run_expert(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from terrains import check_observers, load_terrain, parse_observers

    from ..expert.planner import ExpertPlanner
    from ..path import Waypoint

    start, goal = Waypoint.parse(args.start), Waypoint.parse(args.goal)
    if not args.time_s > 0:
        raise NoeError(f"--time-s must be positive, got {args.time_s}")
    if args.seed < 0:
        raise NoeError(f"--seed must be non-negative, got {args.seed}")
    if args.out.parent and not args.out.parent.is_dir():
        raise NoeError(f"output directory {args.out.parent} does not exist")
    if args.exposure_weight is not None and not args.exposure_weight >= 0:
        raise NoeError(f"--exposure-weight must be non-negative, got {args.exposure_weight}")
    observers = () if args.observers is None else parse_observers(args.observers)
    weight = {} if args.exposure_weight is None else {"gamma": args.exposure_weight}
    config = vehicle_config(args.vehicle, ExpertConfig(time_budget_s=args.time_s, algorithm=args.algorithm, **weight))
    emap = load_terrain(args.terrain)
    observers = check_observers(emap, observers)
    planner = ExpertPlanner(emap, config)
    check_request(planner, start, goal)
    with tqdm(total=round(args.time_s, 2), unit="s", desc="expert", file=sys.stderr,
              bar_format="{desc}: {bar} {n:.1f}/{total:.1f} s{postfix}") as bar:
        def progress(elapsed_s: float, cost: float | None) -> None:
            bar.n = round(min(elapsed_s, args.time_s), 2)
            bar.set_postfix_str("no path yet" if cost is None else f"cost {cost:.1f}")

        path = planner.plan(start, goal, seed=args.seed, on_progress=progress, observers=observers)
        bar.n = bar.total
        bar.refresh()
    doc = path.to_json(emap, observers)
    atomic_write_bytes(args.out, (json.dumps(doc) + "\n").encode())
    if not path.feasible:
        print(f"noe expert: no feasible path: {path.reason} (wrote {args.out})", file=sys.stderr)
        return 1
    print(f"noe expert: {doc['length_m']:.1f} m, mean z {doc['mean_z_m']:.1f} m, min clearance "
          f"{doc['min_clearance_m']:.1f} m, cost {path.extras['cost']:.1f}, first solution after "
          f"{path.extras['first_solution_s']:.2f} s, {len(path.positions)} samples{_seen(doc)} -> {args.out}",
          file=sys.stderr)
    return 0


def _seen(doc: dict) -> str:
    """``, 34 % seen by 1.2 observers on average`` when the plan named observers."""
    exposure = doc.get("exposure")
    if not exposure:
        return ""
    return f", {100 * exposure['share']:.0f} % seen (by {exposure['mean_observers']:.2f} observers on average)"


def check_request(planner: Any, start: Any, goal: Any) -> None:
    """Refuse at once what no budget can fix: an end outside the map, under the terrain or outside
    the layers (:meth:`ExpertPlanner.resolve`), or start and goal closer than the goal tolerance."""
    resolved = planner.resolve(start, goal)
    if isinstance(resolved, Refusal):
        raise resolved.error()
    (sx, sy, *_), (gx, gy, *_) = resolved
    apart = math.hypot(gx - sx, gy - sy)
    if apart < planner.config.goal_tolerance_m:
        raise NoeError(f"start and goal are {apart:.2f} m apart, within the goal tolerance "
                       f"({planner.config.goal_tolerance_m:g} m): nothing to plan")
