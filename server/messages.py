"""The wire schema: every message the planning server sends or receives, and nothing else.

Each message is a frozen msgspec ``Struct`` whose fields carry a docstring; choices are
``Literal``; arrays are nested JSON lists with their shape in the docstring. zenoh and HTTP carry
the same JSON, so a client in any language needs only this page, or the JSON Schema made from it
(:func:`schema_json`: ``noe schema``, ``GET /schema``, ``<prefix>/schema``). Frames follow
docs/CONVENTIONS.md: metres, radians, x east, y north, z up and absolute (not above ground), yaw
from +x counter-clockwise, quaternions ``wxyz``.

Every number, string and list of a request (:data:`REQUESTS`) declares its bound in its annotation
(``Annotated[float, msgspec.Meta(ge=lo, le=hi)]``, ``Meta(max_length=n)``, ``Meta(pattern=...)``;
a test walks them), so a new field plugs in by declaring its bound; decoding checks them
(:mod:`server.codec`), and :func:`check_bounds` checks a message built in Python the same way.
What depends on the terrain (on the map, above the ground, under the ceiling) is checked by the
service's ``resolve`` step, which knows the map.

A new field is optional (it has a default), so that every older client's requests stay valid; it
goes at the end of its message (fields are positional in the order written here).
"""

from __future__ import annotations

import base64
import functools
import json
import math
import typing
import zlib
from typing import Annotated, Any, Literal

import numpy as np
from msgspec import Meta

from models.mission import SUFFIXES, AltitudeReference, MissionFormat
from terrains.elevation_map import ElevationMap
from terrains.observers import MAX_OBSERVERS

from .codec import Message as Message
from .codec import MessageError as MessageError
from .codec import PayloadTooLarge as PayloadTooLarge
from .codec import Request, json_schema
from .codec import check_bounds as check_bounds

API_VERSION = "3.5"
"""Version of this wire interface, carried by health and every reply. The minor number grows when
a message gains an optional field (old clients and servers keep working with new ones); the major
number when something a client relies on changes: a field removed, renamed or retyped, a default or
a meaning changed, a bound tightened so that a request valid before is refused."""
MAX_REQUEST_BYTES = 64 * 1024
"""Largest request payload accepted; a plan request is a few hundred bytes."""
MAX_MISSION_BYTES = 16 * 1024 * 1024
"""Largest mission request: it carries a whole path (an expert's 0.15 m samples: about 150 bytes each
with a plan reply's other fields)."""
MAX_PATH_POINTS = 100_000
"""Most waypoints a mission request's path may hold (15 km of an expert's samples)."""
MAX_COORDINATE_M = 1e10
"""Largest magnitude of a coordinate: beyond any map (the service says "outside the map" for what
lies between), and far enough from float32's range that arithmetic on it stays finite."""
MAX_TIMEOUT_S = 600.0
"""Largest per-request budget accepted."""
MAX_SEED = 2**31 - 1
"""Largest expert seed (OMPL's generator takes 32-bit seeds)."""
MIN_SPEED_MPS = 0.5
"""Slowest flight: a tenth of the expert's 5 m/s cruise, slow enough to watch a vehicle creep along a
ridge; slower only multiplies the poses (poses = path length x rate / speed)."""
MIN_RATE_HZ = 1.0
"""Fewest poses a simulated second: one a second still draws a track; fewer leaves gaps of up to
100 m (the largest speed) between poses."""
MIN_TIME_SCALE = 0.1
"""Slowest replay, ten times slower than real time: with :data:`MIN_RATE_HZ`, at most 10 s between two poses."""

MAX_WIND_MPS = 100.0
"""Largest wind component accepted by the schema (the vehicle's own limit is checked at take-off)."""
MAX_POSE_NOISE_M = 100.0
"""Largest pose noise accepted."""
Coordinate = Annotated[float, Meta(ge=-MAX_COORDINATE_M, le=MAX_COORDINATE_M)]
"""Any x, y, z, height or distance in metres; what the terrain allows is checked by the service."""
Latitude = Annotated[float, Meta(ge=-90.0, le=90.0)]
"""WGS84 latitude in degrees; on the map or not is checked by the service."""
Longitude = Annotated[float, Meta(ge=-180.0, le=180.0)]
"""WGS84 longitude in degrees."""
Timeout = Annotated[float, Meta(gt=0.0, le=MAX_TIMEOUT_S)]
"""A request's budget in seconds."""
VehicleName = Annotated[str, Meta(min_length=1, max_length=64)]
"""A vehicle profile's name (``models.vehicle``): a built-in or one the server loaded; the server
says which it knows."""

Planner = Literal["expert", "bc", "ours"]
"""The three planners: the OMPL expert and the two student policies."""
PLANNERS: tuple[Planner, ...] = typing.get_args(Planner)

Mode = Literal["rollout", "single"]
"""How a policy answers: ``rollout`` flies plan after plan from the start to the goal (receding
horizon); ``single`` is the paper's one plan from the start, about 100 m long."""
MODES: tuple[Mode, ...] = typing.get_args(Mode)

GuardName = Literal["map", "onboard", "none"]
"""The guard around a policy's plans (``models.flight.guard``): ``map`` keeps them in the expert's
band, ``onboard`` lifts them over the terrain the policy itself predicts, ``none`` flies them raw."""
GUARD_NAMES: tuple[GuardName, ...] = typing.get_args(GuardName)


# -- requests -----------------------------------------------------------------------------------


class StartPose(Request, frozen=True):
    """Where a plan starts: map ``x, y[, z]``, or on a geo-referenced terrain ``lat, lon[, alt_m]``."""

    x: Coordinate | None = None
    """East, metres from the map's south-west corner (with ``y``; or give ``lat, lon``)."""
    y: Coordinate | None = None
    """North, metres from the map's south-west corner."""
    z: Coordinate | None = None
    """Absolute altitude; ``None`` puts it at the middle of the two elevation layers."""
    yaw: Annotated[float, Meta(ge=-2 * math.pi, le=2 * math.pi)] | None = None
    """Expert only: heading from +x, counter-clockwise; ``None`` faces the goal. Policies always face
    the goal at the start (the paper's protocol, and how they were trained)."""
    lat: Latitude | None = None
    """WGS84 latitude instead of ``x, y`` (with ``lon``); the terrain must be geo-referenced."""
    lon: Longitude | None = None
    """WGS84 longitude."""
    alt_m: Coordinate | None = None
    """With ``lat, lon``: altitude above the terrain file's vertical datum (``z`` of the map)."""


class GoalPoint(Request, frozen=True):
    """Where a plan ends: map ``x, y[, z]``, or ``lat, lon[, alt_m]``."""

    x: Coordinate | None = None
    """East, metres (with ``y``; or give ``lat, lon``)."""
    y: Coordinate | None = None
    """North, metres."""
    z: Coordinate | None = None
    """Absolute altitude; ``None`` puts it at the middle of the two elevation layers."""
    lat: Latitude | None = None
    """WGS84 latitude instead of ``x, y`` (with ``lon``)."""
    lon: Longitude | None = None
    """WGS84 longitude."""
    alt_m: Coordinate | None = None
    """With ``lat, lon``: altitude above the vertical datum."""


class ObserverSpec(Request, frozen=True):
    """Someone on the ground the flight hides from (``terrains.observers``; at most 16 a request)."""

    x: Coordinate | None = None
    """East, metres; must be on the map (with ``y``; or give ``lat, lon``)."""
    y: Coordinate | None = None
    """North, metres; must be on the map."""
    height_m: Coordinate = 2.0
    """Eye height above the terrain, at least 0 (``terrains.observers`` says why not, below)."""
    range_m: Coordinate | None = None
    """Farthest horizontal distance seen, positive; ``None``: no limit."""
    lat: Latitude | None = None
    """WGS84 latitude instead of ``x, y`` (with ``lon``); the terrain must be geo-referenced."""
    lon: Longitude | None = None
    """WGS84 longitude."""


class PlanRequest(Request, frozen=True):
    """``noe/plan`` and ``POST /plan``: plan one path from start to goal."""

    planner: Planner
    """Which planner answers."""
    start: StartPose
    """Start pose."""
    goal: GoalPoint
    """Goal point."""
    timeout_s: Timeout | None = None
    """Seconds: the expert plans this long (the reply may take up to 15 s more, then it is an error);
    a policy plan not done within it is an error. ``None``: the server's default."""
    include_images: bool = False
    """Policies only: also return the camera images the plan was made from (base64 PNG)."""
    seed: Annotated[int, Meta(ge=0, le=MAX_SEED)] = 0
    """Expert only: the RRT* random seed, so a request can be repeated exactly."""
    observers: Annotated[list[ObserverSpec], Meta(max_length=MAX_OBSERVERS)] | None = None
    """Observers to measure the reply's ``exposure`` against; the expert also plans to hide from them."""
    mode: Mode | None = None
    """Policies only: ``rollout`` (``None``'s meaning: a path from start to goal) or ``single``."""
    guard: GuardName = "map"
    """Policies only: the guard around every plan; the reply says which ran and what it changed."""
    request_id: Annotated[str, Meta(max_length=64, pattern="^[A-Za-z0-9_-]{1,64}$")] | None = None
    """Client-chosen id (1-64 letters, digits, ``-`` or ``_``): echoed in the reply, and over zenoh
    a policy rollout publishes a :class:`PlanProgress` on ``<prefix>/plan/progress/<request_id>``
    after each plan. ``None``: the server picks the reply's id and publishes no progress."""
    vehicle: VehicleName = "paper"
    """The vehicle profile planned for (``paper``, ``fixed-wing`` or one the server loaded; health
    lists them): its limits, band and speed. A policy flies it only if it is the policy's training
    world scaled (every length times k, angles the same): then in that world's frame, the reply
    saying ``policy_scale``; otherwise the policy is refused with the reason (the expert still plans)."""


class WindSpec(Request, frozen=True):
    """The wind a simulated flight is flown in: a mean field and seeded gusts (``models.flight.fixed_wing``)."""

    east_mps: Annotated[float, Meta(ge=-MAX_WIND_MPS, le=MAX_WIND_MPS)] = 0.0
    """Mean wind towards the east, m/s."""
    north_mps: Annotated[float, Meta(ge=-MAX_WIND_MPS, le=MAX_WIND_MPS)] = 0.0
    """Mean wind towards the north, m/s."""
    gust_mps: Annotated[float, Meta(ge=0.0, le=MAX_WIND_MPS)] = 0.0
    """Standard deviation of each horizontal gust component (the vertical one has half), m/s."""
    seed: Annotated[int, Meta(ge=0, le=MAX_SEED)] = 0
    """Seed of the gusts: the same seed, the same flight."""


class FlightRequest(Request, frozen=True):
    """``noe/fly`` (zenoh only: HTTP cannot stream the poses): a simulated vehicle flies from start to goal."""

    planner: Planner
    """``bc``/``ours`` re-plan from renders at the vehicle's pose (receding horizon); ``expert`` plans once."""
    start: StartPose
    """Start pose."""
    goal: GoalPoint
    """Goal point; the flight ends within the goal tolerance of it."""
    speed_mps: Annotated[float, Meta(ge=MIN_SPEED_MPS, le=100.0)] | None = None
    """Flight speed; ``None``: the expert's cruise speed (5 m/s)."""
    rate_hz: Annotated[float, Meta(ge=MIN_RATE_HZ, le=200.0)] = 20.0
    """Pose publications per second of simulated time."""
    time_scale: Annotated[float, Meta(ge=MIN_TIME_SCALE, le=100.0)] = 1.0
    """Simulated seconds per wall-clock second (``> 1`` flies faster than real time). A flight's
    poses and its wall-clock time are capped too (``server.flight``)."""
    timeout_s: Timeout | None = None
    """Budget of each plan the flight makes. ``None``: server default."""
    guard: GuardName = "map"
    """Policies only: the guard around every plan flown (a flight never flies under the terrain:
    a plan that would is not flown, whatever the guard)."""
    wind: WindSpec | None = None
    """The wind flown in; ``None``: still air. A mean plus three gust sigmas over 60 % of the
    airspeed is refused (the vehicle could not make headway, nor keep a loiter)."""
    pose_noise_m: Annotated[float, Meta(ge=0.0, le=MAX_POSE_NOISE_M)] = 0.0
    """Standard deviation, per axis, of the error in the position the planners see."""
    vehicle: VehicleName = "paper"
    """The vehicle profile flown (as a plan request's): a policy plans each step through its training
    world scaled, when the vehicle is that world scaled, and is refused otherwise."""


MISSION_FORMATS: tuple[MissionFormat, ...] = typing.get_args(MissionFormat)
ALTITUDE_REFERENCES: tuple[AltitudeReference, ...] = typing.get_args(AltitudeReference)
MISSION_SUFFIXES: dict[str, str] = SUFFIXES
"""The file name ending of each mission format (``.plan``, ``.waypoints``, ...), for clients that save one."""


class MissionPath(Request, frozen=True, forbid_unknown_fields=False):
    """The path of a mission request: a :class:`PlanReply` or a ``path.json`` as it is (fields other
    than these are ignored)."""

    waypoints: Annotated[list[Annotated[list[Coordinate], Meta(min_length=3, max_length=3)]],
                         Meta(max_length=MAX_PATH_POINTS)]
    """(T, 3) map positions, metres."""
    planner: Annotated[str, Meta(max_length=64)] = "unknown"
    """Who planned it (carried into the file)."""
    length_m: Coordinate | None = None
    """The path's length, carried into GeoJSON and KML."""
    mean_z_m: Coordinate | None = None
    """Its mean altitude, carried into GeoJSON and KML."""
    min_clearance_m: Coordinate | None = None
    """Its smallest height above the terrain, carried into GeoJSON and KML."""
    vehicle: VehicleName | None = None
    """The vehicle it was planned for (a plan reply says; a ``path.json`` does not)."""


class MissionRequest(Request, frozen=True):
    """``noe/mission`` and ``POST /mission``: a path as a mission file (``models.mission``); the reply is
    the file's text (HTTP: with its media type), or an error that says where the legs leave the band."""

    path: MissionPath
    """The path, as a plan reply or ``path.json`` gives it."""
    format: MissionFormat
    """``qgc`` (QGroundControl .plan), ``wpl`` (MAVLink QGC WPL 110), ``geojson`` or ``kml``."""
    altitude: AltitudeReference = "amsl"
    """Altitudes above the vertical datum (``amsl``), home (``relative``) or the terrain (``terrain``)."""
    vehicle: VehicleName | None = None
    """The vehicle profile whose band the legs keep to and whose turn radius is the acceptance radius
    (as a plan request's). ``None``: the one the path was planned for, else ``paper``; a path planned
    for another vehicle is refused."""


REQUESTS: tuple[type[Message], ...] = (PlanRequest, FlightRequest, MissionRequest)
"""The messages clients send; every number, string and list in them carries a bound."""


# -- replies ------------------------------------------------------------------------------------


class ErrorReply(Message, frozen=True):
    """Sent instead of a reply (zenoh ``reply_err``, HTTP 4xx/5xx) when a request fails."""

    error: str
    """One line saying what was wrong."""
    request_id: str = ""
    """The request's id, as the server's log names it (empty where the request never got one)."""
    api_version: str = API_VERSION
    """The wire interface's version (:data:`API_VERSION`) that the server speaks."""


class PlanImages(Message, frozen=True):
    """The inputs and the depth prediction of a policy plan, each a base64 PNG (``server.images``
    encodes and decodes them)."""

    rgb_forward: str
    """Forward camera, 8-bit RGB PNG (H, W, 3)."""
    rgb_tilted: str
    """Camera tilted down 30 degrees, 8-bit RGB PNG (H, W, 3)."""
    depth: str
    """Rendered (ground truth) forward depth, 16-bit grey PNG: metres = value / 65535 * ``depth_max_m``."""
    predicted_depth: str
    """The policy's predicted forward depth, encoded like ``depth``."""
    depth_max_m: float
    """Depth that the 16-bit value 65535 stands for (the camera's far clip)."""



class ExposureReply(Message, frozen=True):
    """What the request's observers see of the path (``terrains.exposure``)."""

    share: float | None
    """Share of the path's length seen by at least one observer, 0..1; ``None`` without a path."""
    mean_observers: float | None
    """Length-weighted mean number of observers that see the path; ``None`` without a path."""


class PlanRepairs(Message, frozen=True):
    """What the guard and the flyable-path step changed in a policy's answer (``models.flight.Repairs``)."""

    plans: int
    """Plans the guard looked at."""
    plans_changed: int
    """Plans whose flown part it moved by more than 1 cm."""
    waypoints_lifted: int
    """Waypoints raised over the floor (onboard) or into the band (map)."""
    waypoints_lowered: int
    """Waypoints lowered under the band's top (map)."""
    modes_switched: int
    """Plans where the onboard guard flew another mode than the lowest-cost one."""
    waypoints_dropped: int
    """Waypoints left out (bunched, outside the map, or unreachable by an Owen curve)."""
    mean_height_added_m: float
    """Arc-length mean of (flown z - the raw plan's z) over the path; negative: lowered."""
    max_height_added_m: float
    """Largest lift at any point."""
    max_height_removed_m: float
    """Largest drop at any point."""


class PlanProgress(Message, frozen=True):
    """Published on ``<prefix>/plan/progress/<request_id>`` after each plan of a policy rollout."""

    request_id: str
    """The request's own ``request_id``."""
    planner: Planner
    """The policy rolling out."""
    plans: int
    """Plans made so far."""
    flown_m: float
    """Length of the path committed so far."""
    remaining_m: float
    """Horizontal distance from its end to the goal."""
    waypoints: list[list[float]]
    """(T, 3) the stretch this plan added, thinned to about one point a metre."""


class PlanReply(Message, frozen=True):
    """A planned path: the ``path.json`` form (docs/CONVENTIONS.md) plus the request id and, for policies, the modes."""

    request_id: str
    """Unique per request, echoed in logs and metrics."""
    planner: Planner
    """Which planner made it."""
    feasible: bool
    """The independent check's verdict (``models.expert.verification``, the same dense check as the
    evaluation): the path exists, stays inside the map and above the terrain, keeps the turn radius
    and climb limit, and (a policy's ``rollout``) reaches the goal. False: ``reason`` says what failed first and where."""
    waypoints: list[list[float]]
    """(T, 3) world positions; the expert's and a guarded policy's at 0.15 m spacing; an unguarded
    policy's its own waypoints (``single``: the start then N_T waypoints)."""
    length_m: float
    """Length of the polyline through ``waypoints``."""
    mean_z_m: float | None
    """Mean absolute altitude along the densely interpolated path; ``None`` when there is no path."""
    min_clearance_m: float | None
    """Smallest height above terrain along the dense path; negative hits the terrain; ``None``: no path."""
    planning_time_s: float
    """Server-side time to make the plan (rendering included for policies)."""
    reason: str = ""
    """Why the path is infeasible, the first failure and where ("under the terrain 37.2 m along the path, at (x, y)")."""
    mean_agl_m: float | None = None
    """Mean height above ground along the path."""
    quaternions_wxyz: list[list[float]] | None = None
    """(T, 4) body-to-world attitude at each waypoint."""
    modes: list[list[list[float]]] | None = None
    """Policies: (M, N_T, 3) all candidate paths of the first plan (from the start), world coordinates."""
    mode_costs: list[float] | None = None
    """Policies: (M,) predicted collision cost of each mode of the first plan; the lowest is the policy's choice."""
    chosen_mode: int | None = None
    """Policies: index into ``modes`` of the mode flown from the start (the onboard guard may pick another)."""
    render_ms: float | None = None
    """Policies: time spent rendering the two cameras, all plans together."""
    inference_ms: float | None = None
    """Policies: time spent in the network, all plans together."""
    images: PlanImages | None = None
    """Policies, when the request set ``include_images``: the first plan's inputs and predicted depth."""
    server_id: str = ""
    """The server that made the plan (several can share a prefix: ``server.scaleout``)."""
    exposure: ExposureReply | None = None
    """When the request named observers: how much of the path they see."""
    between_layers: bool | None = None
    """Whether the path stays inside the expert's band everywhere (not part of ``feasible``: the
    band is how low the expert aims, not a safety limit); ``None`` without a path."""
    mode: Mode | None = None
    """Policies: ``rollout`` or ``single``."""
    guard: GuardName | None = None
    """Policies: the guard that ran."""
    reached_goal: bool | None = None
    """Policies: the path ends at the goal (always false for ``single`` unless the one plan gets there)."""
    plans: int | None = None
    """Policies: plans made (renders and forward passes)."""
    repairs: PlanRepairs | None = None
    """Policies: what the guard and the flyable-path step changed."""
    raw_waypoints: list[list[float]] | None = None
    """Policies: (K, 3) the policy's own waypoints for the stretches flown, before the guard."""
    waypoints_geo: list[list[float]] | None = None
    """(T, 3) [lon, lat, altitude above the vertical datum] of each waypoint, WGS84 degrees; only on a
    geo-referenced terrain."""
    agl_m: list[float] | None = None
    """(T,) height of each waypoint above the terrain under it; only on a geo-referenced terrain."""
    vehicle: str = "paper"
    """The vehicle profile the path was planned for and checked against."""
    policy_scale: float | None = None
    """Policies flown through a scaled world: k, the vehicle's lengths over those of the world the
    policy was trained in (the policy planned on the terrain divided by k; the path is multiplied
    back). ``None``: not scaled."""
    api_version: str = API_VERSION
    """The wire interface's version (:data:`API_VERSION`) that the server speaks."""


class Health(Message, frozen=True):
    """``noe/health`` and ``GET /healthz``."""

    version: str
    """noe's package version."""
    planners: list[Planner]
    """Planners that can answer now."""
    missing: dict[str, str]
    """Planners that cannot, with the reason (e.g. no checkpoint)."""
    terrain_id: str
    """Short sha256 of the terrain grid and resolution."""
    terrain_size_m: list[float]
    """(east, north) extent of the terrain."""
    prefix: str
    """zenoh key prefix the server answers under."""
    flights_active: int
    """Simulated vehicles flying now."""
    uptime_s: float
    """Seconds since the server started."""
    preset: str | None = None
    """Configuration preset of the loaded policies (``lite``/``paper``), if any."""
    server_id: str = ""
    """This server among those sharing the prefix; ``<prefix>/server/<server_id>/plan`` reaches it alone."""
    api_version: str = API_VERSION
    """The wire interface's version (:data:`API_VERSION`) that the server speaks."""
    crs: str | None = None
    """The terrain's CRS (``EPSG:N``); ``None`` for a terrain in a local frame only."""
    bounds_lonlat: list[float] | None = None
    """(4,) west, south, east, north of the terrain in WGS84 degrees; ``None`` without a CRS."""
    router_connected: bool | None = None
    """Whether the server's zenoh session reaches a router now; ``None`` when it is configured to
    connect to none (a lone peer, or the router itself)."""
    vehicles: list[str] | None = None
    """The vehicle profiles a request may name (the built-ins and those the server loaded)."""


class FlightStarted(Message, frozen=True):
    """Reply to a flight request: where to listen."""

    vehicle_id: str
    """Identifies the vehicle in the key expressions below."""
    pose_key: str
    """Key expression of its :class:`VehiclePose` publications."""
    plan_key: str
    """Key expression of its :class:`VehiclePlan` publications."""
    vehicle: str = "paper"
    """The vehicle profile flown."""
    api_version: str = API_VERSION
    """The wire interface's version (:data:`API_VERSION`) that the server speaks."""


class VehiclePose(Message, frozen=True):
    """Published on ``<prefix>/vehicle/<id>/pose`` at the flight's rate, in order."""

    vehicle_id: str
    """The flying vehicle."""
    seq: int
    """0, 1, 2, ... with no gaps; a receiver can detect loss and order."""
    t: float
    """Simulated seconds since take-off."""
    position: list[float]
    """(3,) world position."""
    quaternion_wxyz: list[float]
    """(4,) body-to-world attitude (body x along the velocity)."""
    done: bool = False
    """True on the last pose of the flight."""
    reason: str = ""
    """On the last pose: ``reached goal``; ``loitering: ...`` when the flight ended on its verified
    backup, saying why no plan could be committed; else why it stopped."""
    cross_track_m: float = 0.0
    """Horizontal distance from the vehicle to the stretch it is flying (the path-following error)."""
    backup: BackupLoiter | None = None
    """The verified loiter the vehicle can fly from the end of what it has committed; on the last
    pose, the one it ends on when it ends ``loitering``, else ``None``."""
    interventions: int = 0
    """Backups flown so far: times no candidate plan could be committed."""


class BackupLoiter(Message, frozen=True):
    """A verified loiter circle (``models.flight.gatekeeper``)."""

    x: float
    """East of the centre, metres."""
    y: float
    """North of the centre, metres."""
    z: float
    """Altitude once any climb-out is done."""
    radius_m: float
    """Ground radius: the turn radius grown for the wind."""


class VehiclePlan(Message, frozen=True):
    """Published on ``<prefix>/vehicle/<id>/plan`` each time the vehicle (re-)plans."""

    vehicle_id: str
    """The flying vehicle."""
    seq: int
    """0, 1, 2, ... per vehicle."""
    t: float
    """Simulated seconds since take-off when the plan was made."""
    plan: PlanReply
    """The plan, as ``noe/plan`` would have returned it."""


class TerrainReply(Message, frozen=True):
    """``noe/terrain`` and ``GET /terrain``: the elevation grid, for drawing and client-side checks."""

    terrain_id: str
    """Short sha256 of the grid and resolution."""
    resolution_m: float
    """Grid spacing in metres."""
    shape: list[int]
    """(ny, nx) node counts; node [i, j] is at x = j * resolution, y = i * resolution."""
    elevations_zlib_b64: str
    """The (ny, nx) grid as little-endian float32, row 0 southern, zlib-compressed, base64."""
    train_rects: list[list[float]]
    """(K, 4) rectangles (x_min, y_min, x_max, y_max) of the training quarter, where data was collected."""
    unseen_rects: list[list[float]]
    """(K, 4) rectangles of the unseen region (the rest of the map), where policies are evaluated."""
    api_version: str = API_VERSION
    """The wire interface's version (:data:`API_VERSION`) that the server speaks."""
    crs: str | None = None
    """The terrain's CRS (``EPSG:N``); ``None`` for a terrain in a local frame only."""
    bounds_lonlat: list[float] | None = None
    """(4,) west, south, east, north in WGS84 degrees; ``None`` without a CRS."""
    crs_wkt: str | None = None
    """The CRS as WKT, for a client that maps x, y to lon/lat itself (``terrains.geo.GeoReference``)."""
    origin: list[float] | None = None
    """(2,) the south-west node's coordinates in the CRS: world = origin + (x, y) in the CRS's units."""
    vertical_datum: str | None = None
    """What altitudes are above (``"unknown"`` when the source did not say); ``None`` without a CRS."""

    @classmethod
    def of(cls, emap: ElevationMap, terrain_id: str, train_rects: Any, unseen_rects: Any) -> TerrainReply:
        raw = np.ascontiguousarray(emap.elevations, dtype="<f4").tobytes()
        geo = emap.geo
        place: dict[str, Any] = {} if geo is None else {
            "crs": geo.crs_label, "bounds_lonlat": list(geo.bounds_lonlat(emap.size_m)), "crs_wkt": geo.crs_wkt,
            "origin": list(geo.origin), "vertical_datum": geo.vertical_datum}
        return cls(terrain_id, emap.resolution_m, list(emap.shape), base64.b64encode(zlib.compress(raw, 6)).decode(),
                   [list(map(float, r)) for r in train_rects], [list(map(float, r)) for r in unseen_rects], **place)

    def elevation_map(self) -> ElevationMap:
        raw = zlib.decompress(base64.b64decode(self.elevations_zlib_b64))
        grid = np.frombuffer(raw, dtype="<f4").reshape(self.shape)
        geo = None
        if self.crs_wkt is not None and self.origin is not None:
            from terrains.geo import GeoReference

            geo = GeoReference(self.crs_wkt, (self.origin[0], self.origin[1]), self.vertical_datum or "unknown")
        return ElevationMap(grid.astype(np.float32), self.resolution_m, geo)


REPLIES: tuple[type[Message], ...] = (PlanReply, Health, TerrainReply, FlightStarted, ErrorReply)
"""The answers to queries; each carries ``api_version``."""
PUBLICATIONS: tuple[type[Message], ...] = (PlanProgress, VehiclePose, VehiclePlan)
"""What the server publishes unasked."""


@functools.cache
def schema_json() -> bytes:
    """The JSON Schema (draft 2020-12) of every message, made from the types above: ``requests``,
    ``replies`` and ``publications`` map each message's name to its definition in ``$defs``."""
    document = json_schema({"requests": REQUESTS, "replies": REPLIES, "publications": PUBLICATIONS},
                           title="noe wire interface", api_version=API_VERSION)
    return json.dumps(document, indent=1).encode()
