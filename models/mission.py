"""Missions an autopilot and a GIS load, from any planner's path on a geo-referenced terrain.

One module for the CLI (``noe mission``), the server (``noe/mission``, ``POST /mission``) and the
console's download button: :func:`export_mission` takes a ``path.json`` (or a plan reply), the
terrain it was planned on and the vehicle's band, and returns the file's text.

An autopilot flies straight legs between waypoints, not the Owen curves a planner samples every
0.15 m, so the path is first reduced to waypoints whose legs stay between the vehicle's elevation
layers (``ExpertConfig.min_clearance_m`` .. ``max_clearance_m`` above the DEM): a Douglas-Peucker
split that, instead of a distance tolerance, splits any leg that leaves the band at the sample
farthest from it, until every leg stays in (two consecutive samples are the path itself, which must
be in the band to begin with). The legs are then checked independently by
:func:`models.expert.verification.verify_path`'s dense checks (inside the map, above the terrain,
between the layers, within the climb limit; the corners are the autopilot's turns); a mission that
would leave the band is refused with where and by how much, never written.

Altitudes (``altitude``): ``amsl`` — above the terrain file's vertical datum (MAVLink frame 0);
``relative`` — above home, the ground under the path's first point (frame 3); ``terrain`` — above the
DEM under each waypoint (frame 10: the autopilot follows its own terrain data between waypoints,
holding a height above ground between the two waypoints', which the band also contains).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

import numpy as np

from terrains.elevation_map import ElevationMap
from terrains.errors import NoeError
from terrains.geo import path_geo, require_geo
from terrains.layers import ElevationLayers
from terrains.polyline import densify

from .config import ExpertConfig
from .expert.verification import CHECK_STEP_M, verify_path

MissionFormat = Literal["qgc", "wpl", "geojson", "kml"]
AltitudeReference = Literal["amsl", "relative", "terrain"]
FORMATS: tuple[str, ...] = get_args(MissionFormat)
ALTITUDES: tuple[str, ...] = get_args(AltitudeReference)
SUFFIXES = {"qgc": ".plan", "wpl": ".waypoints", "geojson": ".geojson", "kml": ".kml"}
"""The file name ending each format is known by."""
MEDIA_TYPES = {"qgc": "application/json", "wpl": "text/plain; charset=utf-8", "geojson": "application/geo+json",
               "kml": "application/vnd.google-earth.kml+xml"}
"""What a server calls each format's text."""
MAV_FRAME = {"amsl": 0, "relative": 3, "terrain": 10}
"""MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_GLOBAL_TERRAIN_ALT."""
QGC_ALTITUDE_MODE = {"amsl": 2, "relative": 1, "terrain": 4}
"""QGroundControl's AltitudeMode: absolute, relative, terrain frame."""
MAV_CMD_NAV_WAYPOINT = 16
LEG_KINDS = ("outside the map", "under the terrain", "outside the elevation layers", "climb too steep")
"""What a leg may not do; a waypoint's corner is the autopilot's turn, not a constraint here."""


class MissionError(NoeError):
    """A mission that cannot be made: a path outside the band, an unknown format (a terrain without
    geo-reference is :class:`terrains.geo.GeoError`'s)."""


@dataclass(frozen=True)
class Mission:
    """Waypoints an autopilot flies straight between, placed on the Earth."""

    planner: str
    """Who planned the path."""
    positions: np.ndarray
    """(N, 3) map x, y, z of the waypoints, metres (z above the vertical datum)."""
    lonlat: np.ndarray
    """(N, 2) WGS84 longitude and latitude of the waypoints, degrees."""
    altitudes_m: np.ndarray
    """(N,) altitude of each waypoint in the ``altitude`` reference."""
    altitude: AltitudeReference
    """What ``altitudes_m`` is measured from."""
    home: tuple[float, float, float]
    """Longitude, latitude and altitude above the datum of home: the ground under the first waypoint."""
    acceptance_radius_m: float
    """How close counts as reaching a waypoint."""
    cruise_speed_mps: float
    """The vehicle's speed along the legs."""
    crs: str
    """The terrain's CRS (``EPSG:N``)."""
    vertical_datum: str
    """What ``amsl`` altitudes are above."""
    properties: dict[str, Any] = field(default_factory=dict)
    """The path's metrics (``length_m``, ``mean_z_m``, ...), carried into GeoJSON and KML."""


def export_mission(path: dict[str, Any], emap: ElevationMap, fmt: str, altitude: str = "amsl",
                   config: ExpertConfig | None = None, acceptance_radius_m: float | None = None) -> str:
    """The text of ``path`` as a mission file of format ``fmt``: the one entry point for every caller."""
    if fmt not in FORMATS:
        raise MissionError(f"unknown mission format {fmt!r}: use one of {', '.join(FORMATS)}")
    return mission_text(build_mission(path, emap, altitude, config, acceptance_radius_m), fmt)


def build_mission(path: dict[str, Any], emap: ElevationMap, altitude: str = "amsl",
                  config: ExpertConfig | None = None, acceptance_radius_m: float | None = None) -> Mission:
    """Reduce ``path`` (a ``path.json`` dict) to checked straight legs and place them on the Earth."""
    if altitude not in ALTITUDES:
        raise MissionError(f"unknown altitude reference {altitude!r}: use one of {', '.join(ALTITUDES)}")
    geo = require_geo(emap)
    config = ExpertConfig() if config is None else config
    radius = config.turn_radius_m if acceptance_radius_m is None else acceptance_radius_m
    if not (math.isfinite(radius) and radius > 0):
        raise MissionError(f"acceptance radius must be a positive number of metres, got {radius}")
    positions = _path_positions(path)
    layers = ElevationLayers.build(emap, config.min_clearance_m, config.max_clearance_m, config.clearance_mode)
    _check(positions, emap, config, layers, "the path")
    waypoints = positions[reduce_to_legs(positions, layers)]
    _check(waypoints, emap, config, layers, "the mission's legs")
    placed, agl = path_geo(emap, waypoints)
    lon, lat = placed[:, 0], placed[:, 1]
    ground = waypoints[:, 2] - agl
    reference = {"amsl": 0.0, "relative": ground[0], "terrain": ground}[altitude]
    properties: dict[str, Any] = {k: path[k] for k in ("length_m", "mean_z_m", "min_clearance_m", "planning_time_s", "feasible")
                                  if path.get(k) is not None}
    return Mission(str(path.get("planner", "unknown")), waypoints, np.column_stack([lon, lat]),
                   waypoints[:, 2] - reference, altitude,  # type: ignore[arg-type]
                   (float(lon[0]), float(lat[0]), float(ground[0])), float(radius), config.cruise_speed_mps,
                   geo.crs_label, geo.vertical_datum, properties)


def _path_positions(path: Any) -> np.ndarray:
    if not isinstance(path, dict) or "waypoints" not in path:
        raise MissionError("a mission needs a path: a path.json or plan reply with 'waypoints' [[x, y, z], ...]")
    try:
        p = np.asarray(path["waypoints"], dtype=np.float64)
    except (TypeError, ValueError):
        raise MissionError("the path's waypoints must be [[x, y, z], ...] of numbers") from None
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 2:
        raise MissionError(f"the path's waypoints must be at least two [x, y, z], got shape {p.shape}")
    if not np.isfinite(p).all():
        raise MissionError("the path's waypoints contain NaN or infinite values")
    return p


def reduce_to_legs(positions: np.ndarray, layers: ElevationLayers) -> np.ndarray:
    """Indices of the samples to keep as waypoints so that every straight leg between them stays
    between the layers; first and last always kept."""
    keep = {0, len(positions) - 1}
    stack = [(0, len(positions) - 1)]
    while stack:
        i, j = stack.pop()
        if j - i < 2 or _leg_inside(positions[i], positions[j], layers):
            continue
        k = i + 1 + int(np.argmax(_off_chord(positions[i + 1 : j], positions[i], positions[j])))
        keep.add(k)
        stack += [(i, k), (k, j)]
    return np.array(sorted(keep))


def _leg_inside(a: np.ndarray, b: np.ndarray, layers: ElevationLayers) -> bool:
    dense = densify(np.stack([a, b]), CHECK_STEP_M)
    return bool(layers.contains(dense[:, 0], dense[:, 1], dense[:, 2]).all())


def _off_chord(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance of each point from the segment a-b, metres."""
    d = b - a
    t = np.clip((points - a) @ d / max(float(d @ d), 1e-12), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * d), axis=1)


def _check(points: np.ndarray, emap: ElevationMap, config: ExpertConfig, layers: ElevationLayers, what: str) -> None:
    """Refuse ``points`` (as straight legs) where they leave the band: the first place and by how much."""
    found = [f for f in verify_path(points, emap, config, layers).failures if f.kind in LEG_KINDS]
    if not found:
        return
    f = found[0]
    lon, lat = emap.geo.to_lonlat(f.x, f.y) if emap.geo is not None else (math.nan, math.nan)
    band = f"{config.min_clearance_m:g}-{config.max_clearance_m:g} m above the terrain"
    raise MissionError(f"{what} cannot be flown in the band {band}: {f.describe()} "
                       f"(lat {float(lat):.6f}, lon {float(lon):.6f}); no mission written")


def mission_vehicle(planned: Any, requested: str | None) -> str:
    """The vehicle whose band and turn radius a mission keeps to: the one ``requested``, else the one
    the path was ``planned`` for, else ``paper``. A path planned for another vehicle than the one
    requested is refused: its turns and heights are that vehicle's."""
    if planned is not None and not (isinstance(planned, str) and planned):
        raise MissionError(f"the path's vehicle must be a profile's name, got {planned!r}")
    if requested is not None and planned is not None and requested != planned:
        raise MissionError(f"the path was planned for vehicle {planned!r}, not {requested!r}: name the vehicle "
                           "it was planned for, or none")
    return requested or planned or "paper"


def mission_text(m: Mission, fmt: str) -> str:
    """``m`` written in format ``fmt``."""
    writers = {"qgc": qgc_plan, "wpl": wpl_text, "geojson": geojson_text, "kml": kml_text}
    if fmt not in writers:
        raise MissionError(f"unknown mission format {fmt!r}: use one of {', '.join(FORMATS)}")
    return writers[fmt](m)


def qgc_plan(m: Mission) -> str:
    """QGroundControl's ``.plan`` (JSON, fileType Plan, version 1): one NAV_WAYPOINT per waypoint."""
    items = []
    for n, ((lon, lat), alt) in enumerate(zip(m.lonlat.tolist(), m.altitudes_m.tolist(), strict=True)):
        items.append({
            "AMSLAltAboveTerrain": None, "Altitude": alt, "AltitudeMode": QGC_ALTITUDE_MODE[m.altitude],
            "autoContinue": True, "command": MAV_CMD_NAV_WAYPOINT, "doJumpId": n + 1, "frame": MAV_FRAME[m.altitude],
            "params": [0, m.acceptance_radius_m, 0, None, lat, lon, alt], "type": "SimpleItem",
        })
    home_lon, home_lat, home_alt = m.home
    plan = {
        "fileType": "Plan", "version": 1, "groundStation": "noe",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "mission": {"version": 2, "firmwareType": 0, "vehicleType": 1, "cruiseSpeed": m.cruise_speed_mps,
                    "hoverSpeed": m.cruise_speed_mps, "globalPlanAltitudeMode": QGC_ALTITUDE_MODE[m.altitude],
                    "plannedHomePosition": [home_lat, home_lon, home_alt], "items": items},
    }
    return json.dumps(plan, indent=2) + "\n"


def wpl_text(m: Mission) -> str:
    """MAVLink's plain-text mission (QGC WPL 110), written by pymavlink's own loader: item 0 is home."""
    import os
    import tempfile

    from pymavlink import mavutil, mavwp

    loader = mavwp.MAVWPLoader()
    home_lon, home_lat, home_alt = m.home
    rows = [(0, home_lat, home_lon, home_alt)] + [
        (MAV_FRAME[m.altitude], lat, lon, alt) for (lon, lat), alt in zip(m.lonlat.tolist(), m.altitudes_m.tolist(),
                                                                          strict=True)]
    for seq, (frame, lat, lon, alt) in enumerate(rows):
        loader.add(mavutil.mavlink.MAVLink_mission_item_message(
            0, 0, seq, frame, MAV_CMD_NAV_WAYPOINT, int(seq == 0), 1, 0.0, m.acceptance_radius_m, 0.0, 0.0,
            lat, lon, alt))
    fd, name = tempfile.mkstemp(suffix=".waypoints")
    os.close(fd)
    try:
        loader.save(name)
        with open(name) as f:
            return f.read()
    finally:
        os.unlink(name)


def _properties(m: Mission) -> dict[str, Any]:
    return {"planner": m.planner, "altitude": m.altitude, "vertical_datum": m.vertical_datum, "crs": m.crs,
            "waypoints": len(m.positions), "acceptance_radius_m": m.acceptance_radius_m, **m.properties}


def geojson_text(m: Mission) -> str:
    """A GeoJSON FeatureCollection of one LineString of [lon, lat, altitude]; metrics as properties."""
    coords = [[lon, lat, alt] for (lon, lat), alt in zip(m.lonlat.tolist(), m.altitudes_m.tolist(), strict=True)]
    feature = {"type": "Feature", "geometry": {"type": "LineString", "coordinates": coords},
               "properties": _properties(m)}
    return json.dumps({"type": "FeatureCollection", "features": [feature]}, indent=2) + "\n"


def kml_text(m: Mission) -> str:
    """KML (fastkml): one Placemark with the LineString, ``absolute`` (amsl) or ``relativeToGround``
    (terrain); KML has no altitude relative to a home point, so ``relative`` is refused."""
    from fastkml import kml
    from fastkml.data import Data, ExtendedData
    from fastkml.enums import AltitudeMode
    from fastkml.features import Placemark
    from fastkml.geometry import LineString

    if m.altitude == "relative":
        raise MissionError("KML has no altitude relative to home: use --altitude amsl or terrain for KML")
    mode = AltitudeMode.absolute if m.altitude == "amsl" else AltitudeMode.relative_to_ground
    coords = [(lon, lat, alt) for (lon, lat), alt in zip(m.lonlat.tolist(), m.altitudes_m.tolist(), strict=True)]
    data = ExtendedData(elements=[Data(name=k, value=v if isinstance(v, str) else json.dumps(v))
                                  for k, v in _properties(m).items()])
    placemark = Placemark(name=f"noe {m.planner} mission", extended_data=data,
                          kml_geometry=LineString(altitude_mode=mode, geometry=_line(coords)))
    doc = kml.KML(features=[kml.Document(name="noe mission", features=[placemark])])
    return str(doc.to_string(prettyprint=True))


def _line(coords: list[tuple[float, float, float]]) -> Any:
    from pygeoif.geometry import LineString

    return LineString(coords)
