"""``noe mission``: a planned path as a mission file an autopilot or a GIS loads.

    noe mission path.json --terrain T.tif --format qgc --out mission.plan
    noe mission path.json --terrain T.tif --format wpl --altitude relative --out mission.waypoints
    noe mission path.json --terrain T.tif --format geojson --altitude terrain --out mission.geojson
    noe mission path.json --terrain T.tif --format kml --out mission.kml
    noe mission path.json --terrain T.tif --format qgc --vehicle fixed-wing --out mission.plan

The terrain must be the geo-referenced one the path was planned on (``noe terrain import`` keeps the
CRS). ``--vehicle NAME|FILE.toml`` names the vehicle (default: the one the path says it was planned
for, else ``paper``): its band and turn radius. The path is reduced to waypoints whose straight legs
stay inside the band (the profile's ``min_clearance_m`` .. ``max_clearance_m`` above the DEM;
``--min-clearance-m`` / ``--max-clearance-m`` override either edge), and those legs are checked before
anything is written: a mission that would leave the band is refused
with where and by how much (exit 2, nothing written). Formats: QGroundControl ``.plan`` (qgc), MAVLink
``QGC WPL 110`` (wpl), GeoJSON, KML; altitudes above the vertical datum (amsl), above home (relative)
or above the terrain (terrain).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from terrains.atomic import atomic_write_bytes
from terrains.errors import NoeError


def register(subparsers: argparse._SubParsersAction) -> None:
    from ..mission import ALTITUDES
    from .expert import add_vehicle_argument

    p = subparsers.add_parser("mission", help="a path.json as a QGC .plan, MAVLink WPL, GeoJSON or KML mission",
                              description="Reduce a path to checked straight legs and write a mission file.")
    p.add_argument("path", type=Path, help="path.json (from noe expert, or a plan reply)")
    p.add_argument("--terrain", required=True, type=Path, help="the geo-referenced terrain the path was planned on")
    p.add_argument("--format", required=True, dest="fmt", metavar="FORMAT",
                   help="qgc (QGroundControl .plan), wpl (MAVLink QGC WPL 110), geojson or kml")
    p.add_argument("--altitude", default="amsl", choices=ALTITUDES,
                   help="altitudes above the vertical datum (amsl, default), home (relative) or the terrain")
    p.add_argument("--acceptance-radius-m", type=float, default=None,
                   help="waypoint acceptance radius (default: the vehicle's turn radius)")
    add_vehicle_argument(p, "the one the path was planned for, else paper")
    p.add_argument("--min-clearance-m", type=float, default=None,
                   help="lower edge of the band (default: the vehicle's, 5 m for paper)")
    p.add_argument("--max-clearance-m", type=float, default=None,
                   help="upper edge of the band (default: the vehicle's, 15 m for paper)")
    p.add_argument("--out", required=True, type=Path, help="output mission file")
    p.set_defaults(func=run_mission)


def run_mission(args: argparse.Namespace) -> int:
    from terrains import load_terrain

    from ..config import ExpertConfig
    from ..mission import FORMATS, build_mission, mission_text, mission_vehicle
    from ..vehicle import expert_config_for, load_vehicle

    if args.fmt not in FORMATS:
        raise NoeError(f"unknown mission format {args.fmt!r}: use one of {', '.join(FORMATS)}")
    if args.out.parent and not args.out.parent.is_dir():
        raise NoeError(f"output directory {args.out.parent} does not exist")
    path = _read_path(args.path)
    planned = path.get("vehicle")
    profile = load_vehicle(args.vehicle if args.vehicle is not None else mission_vehicle(planned, None))
    mission_vehicle(planned, profile.name)
    band = {k: v for k, v in (("min_clearance_m", args.min_clearance_m), ("max_clearance_m", args.max_clearance_m))
            if v is not None}
    config = replace(expert_config_for(profile, ExpertConfig()), **band)
    emap = load_terrain(args.terrain)
    mission = build_mission(path, emap, args.altitude, config, args.acceptance_radius_m)
    text = mission_text(mission, args.fmt)
    atomic_write_bytes(args.out, text.encode())
    print(f"noe mission: {len(mission.positions)} waypoints from {len(path['waypoints'])} samples, vehicle "
          f"{profile.name}, legs inside {config.min_clearance_m:g}-{config.max_clearance_m:g} m above the terrain, "
          f"altitudes {args.altitude} ({mission.vertical_datum} datum, {mission.crs}) -> {args.out}", file=sys.stderr)
    return 0


def _read_path(path: Path) -> dict:
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise NoeError(f"{path}: not a JSON path file ({exc})") from None
    if not isinstance(doc, dict):
        raise NoeError(f"{path}: a path file is a JSON object, got {type(doc).__name__}")
    return doc
