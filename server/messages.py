"""The wire schema: every message the planning server sends or receives, and nothing else.

Each message is a dataclass whose fields carry a docstring; choices are ``Literal``; arrays are
nested JSON lists with their shape in the docstring. zenoh and HTTP carry the same JSON, so a
client in any language needs only this page. Frames follow docs/CONVENTIONS.md: metres, radians, x east, y north,
z up and absolute (not above ground), yaw from +x counter-clockwise, quaternions ``wxyz``.

Decoding validates every field against its annotation and raises :class:`MessageError` with the
field's dotted path (``start.x must be a finite number, got 'a'``), so an error reply can say
exactly what was wrong.

Validation comes before any work, in this order (a client's bad input is always a
:class:`MessageError`, never an exception from deeper down):

1. the payload's size (``MAX_REQUEST_BYTES``) and its nesting depth (``MAX_JSON_DEPTH``), before
   parsing: ``json.loads`` raises ``RecursionError`` on deeply nested arrays;
2. parsing, where anything ``json.loads`` refuses (including integers of more than 4300 digits)
   is malformed JSON;
3. every field's type against its annotation (numbers must be finite, also after conversion);
4. every field's bound, declared in the annotation as ``Annotated[float, Range(lo, hi)]``,
   ``Annotated[str, MaxLength(n)]`` or ``Annotated[list[...], MaxLength(n)]``. Every number,
   string and list of a request (:data:`REQUESTS`) carries one (a test walks them), so a new
   field plugs in by declaring its bound. :func:`check_bounds` runs the same checks on a message
   built in Python.

What depends on the terrain (on the map, above the ground, under the ceiling) is checked by the
service's ``resolve`` step, which knows the map.
"""

from __future__ import annotations

import base64
import io
import json
import math
import types
import typing
import zlib
from dataclasses import MISSING, asdict, dataclass, fields
from typing import Annotated, Any, Literal, TypeVar, Union

import numpy as np

from terrains.elevation_map import ElevationMap
from terrains.errors import NoeError
from terrains.observers import MAX_OBSERVERS

MAX_REQUEST_BYTES = 64 * 1024
"""Largest request payload accepted; a plan request is a few hundred bytes."""
MAX_JSON_DEPTH = 16
"""Deepest nesting of JSON arrays and objects accepted; a request needs 3."""
MAX_COORDINATE_M = 1e10
"""Largest magnitude of a coordinate: beyond any map (the service says "outside the map" for what
lies between), and far enough from float32's range that arithmetic on it stays finite."""
MAX_TIMEOUT_S = 600.0
"""Largest per-request budget accepted."""
MAX_SEED = 2**31 - 1
"""Largest expert seed (OMPL's generator takes 32-bit seeds)."""

Planner = Literal["expert", "bc", "ours"]
"""The three planners: the OMPL expert and the two student policies."""

PLANNERS: tuple[Planner, ...] = typing.get_args(Planner)

Mode = Literal["rollout", "single"]
"""How a policy answers: ``rollout`` flies plan after plan from the start to the goal (receding
horizon); ``single`` is the paper's one plan from the start, about 100 m long."""

GuardName = Literal["map", "onboard", "none"]
"""The guard around a policy's plans (``models.flight.guard``): ``map`` keeps them in the expert's
band, ``onboard`` lifts them over the terrain the policy itself predicts, ``none`` flies them raw."""

MODES: tuple[str, ...] = typing.get_args(Mode)
GUARD_NAMES: tuple[str, ...] = typing.get_args(GuardName)

M = TypeVar("M", bound="Message")


class MessageError(NoeError):
    """A payload that does not match the schema; the message names the bad field."""


class PayloadTooLarge(MessageError):
    """A payload over the size limit, refused before it is read or parsed."""


@dataclass(frozen=True)
class Range:
    """Bound of a number field: ``lo <= value <= hi`` (``lo < value`` with ``open_lo``)."""

    lo: float
    """Smallest value accepted."""
    hi: float
    """Largest value accepted."""
    open_lo: bool = False
    """Whether ``lo`` itself is refused (a budget or a rate must be positive)."""

    def check(self, value: float, name: str) -> None:
        if value < self.lo or value > self.hi or (self.open_lo and value == self.lo):
            raise MessageError(f"{name} must be in {'(' if self.open_lo else '['}{self.lo:.12g}, {self.hi:.12g}], "
                               f"got {_short(value)}")


@dataclass(frozen=True)
class MaxLength:
    """Bound of a string or list field: at most ``n`` characters or items."""

    n: int
    """Longest accepted."""

    def check(self, value: str | list, name: str) -> None:
        if len(value) > self.n:
            raise MessageError(f"{name} must have at most {self.n} {'characters' if isinstance(value, str) else 'items'}"
                               f", got {len(value)}")


Bound = Range | MaxLength

COORDINATE = Range(-MAX_COORDINATE_M, MAX_COORDINATE_M)
"""Any x, y, z, height or distance in metres; what the terrain allows is checked by the service."""


class Message:
    """Mixin: JSON (de)serialisation with validation driven by the field annotations."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)  # type: ignore[call-overload]  # every Message subclass is a dataclass; the mixin is not

    def to_json(self) -> bytes:
        return json.dumps(self.to_dict(), allow_nan=False, separators=(",", ":")).encode()

    @classmethod
    def from_dict(cls: type[M], raw: Any, path: str = "") -> M:
        message = _decode_dataclass(cls, raw, path)
        check_bounds(message, path)
        return message

    @classmethod
    def from_json(cls: type[M], payload: bytes | str | None, max_bytes: int | None = None) -> M:
        """Parse and validate; ``max_bytes`` guards request payloads against oversized input."""
        if payload is None or len(payload) == 0:
            raise MessageError(f"empty payload: expected a JSON {cls.__name__}")
        if max_bytes is not None and len(payload) > max_bytes:
            raise PayloadTooLarge(f"payload of {len(payload)} bytes exceeds the limit of {max_bytes} bytes")
        if max_bytes is not None and json_depth(payload, MAX_JSON_DEPTH) > MAX_JSON_DEPTH:
            raise MessageError(f"JSON nested deeper than {MAX_JSON_DEPTH} levels")
        try:
            raw = json.loads(payload)
        except (ValueError, RecursionError) as exc:  # JSONDecodeError, UnicodeDecodeError, int digit limit
            raise MessageError(f"malformed JSON: {_clip(str(exc), 160)}") from None
        return cls.from_dict(raw)


# -- requests -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class StartPose(Message):
    """Where a plan starts."""

    x: Annotated[float, COORDINATE]
    """East, metres from the map's south-west corner."""
    y: Annotated[float, COORDINATE]
    """North, metres from the map's south-west corner."""
    z: Annotated[float, COORDINATE] | None = None
    """Absolute altitude; ``None`` puts it at the middle of the two elevation layers."""
    yaw: Annotated[float, Range(-2 * math.pi, 2 * math.pi)] | None = None
    """Expert only: heading from +x, counter-clockwise; ``None`` faces the goal. Policies always face
    the goal at the start (the paper's protocol, and how they were trained)."""


@dataclass(frozen=True)
class GoalPoint(Message):
    """Where a plan ends."""

    x: Annotated[float, COORDINATE]
    """East, metres."""
    y: Annotated[float, COORDINATE]
    """North, metres."""
    z: Annotated[float, COORDINATE] | None = None
    """Absolute altitude; ``None`` puts it at the middle of the two elevation layers."""


@dataclass(frozen=True)
class ObserverSpec(Message):
    """Someone on the ground the flight hides from (``terrains.observers``; at most 16 a request)."""

    x: Annotated[float, COORDINATE]
    """East, metres; must be on the map."""
    y: Annotated[float, COORDINATE]
    """North, metres; must be on the map."""
    height_m: Annotated[float, COORDINATE] = 2.0
    """Eye height above the terrain, at least 0 (``terrains.observers`` says why not, below)."""
    range_m: Annotated[float, COORDINATE] | None = None
    """Farthest horizontal distance seen, positive; ``None``: no limit."""


@dataclass(frozen=True)
class PlanRequest(Message):
    """``noe/plan`` and ``POST /plan``: plan one path from start to goal."""

    planner: Planner
    """Which planner answers."""
    start: StartPose
    """Start pose."""
    goal: GoalPoint
    """Goal point."""
    timeout_s: Annotated[float, Range(0.0, MAX_TIMEOUT_S, open_lo=True)] | None = None
    """Seconds: the expert plans this long (the reply may take up to 15 s more, then it is an error);
    a policy plan not done within it is an error. ``None``: the server's default."""
    include_images: bool = False
    """Policies only: also return the camera images the plan was made from (base64 PNG)."""
    seed: Annotated[int, Range(0, MAX_SEED)] = 0
    """Expert only: the RRT* random seed, so a request can be repeated exactly."""
    observers: Annotated[list[ObserverSpec], MaxLength(MAX_OBSERVERS)] | None = None
    """Observers to measure the reply's ``exposure`` against; the expert also plans to hide from them."""
    mode: Mode | None = None
    """Policies only: ``rollout`` (``None``'s meaning: a path from start to goal) or ``single``."""
    guard: GuardName = "map"
    """Policies only: the guard around every plan; the reply says which ran and what it changed."""
    request_id: Annotated[str, MaxLength(64)] | None = None
    """Client-chosen id (1-64 letters, digits, ``-`` or ``_``): echoed in the reply, and over zenoh
    a policy rollout publishes a :class:`PlanProgress` on ``<prefix>/plan/progress/<request_id>``
    after each plan. ``None``: the server picks the reply's id and publishes no progress."""


@dataclass(frozen=True)
class FlightRequest(Message):
    """``noe/fly`` (zenoh only: HTTP cannot stream the poses): a simulated vehicle flies from start to goal."""

    planner: Planner
    """``bc``/``ours`` re-plan from renders at the vehicle's pose (receding horizon); ``expert`` plans once."""
    start: StartPose
    """Start pose."""
    goal: GoalPoint
    """Goal point; the flight ends within the goal tolerance of it."""
    speed_mps: Annotated[float, Range(0.0, 100.0, open_lo=True)] | None = None
    """Flight speed; ``None``: the expert's cruise speed (5 m/s)."""
    rate_hz: Annotated[float, Range(0.0, 200.0, open_lo=True)] = 20.0
    """Pose publications per second of simulated time."""
    time_scale: Annotated[float, Range(0.0, 100.0, open_lo=True)] = 1.0
    """Simulated seconds per wall-clock second (``> 1`` flies faster than real time)."""
    timeout_s: Annotated[float, Range(0.0, MAX_TIMEOUT_S, open_lo=True)] | None = None
    """Budget of each plan the flight makes. ``None``: server default."""
    guard: GuardName = "map"
    """Policies only: the guard around every plan flown (a flight never flies under the terrain:
    a plan that would is not flown, whatever the guard)."""


REQUESTS: tuple[type[Message], ...] = (PlanRequest, FlightRequest)
"""The messages clients send; every number, string and list in them carries a bound."""


# -- replies ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ErrorReply(Message):
    """Sent instead of a reply (zenoh ``reply_err``, HTTP 4xx/5xx) when a request fails."""

    error: str
    """One line saying what was wrong."""
    request_id: str = ""
    """The request's id, as the server's log names it (empty where the request never got one)."""


@dataclass(frozen=True)
class PlanImages(Message):
    """The inputs and the depth prediction of a policy plan, each a base64 PNG."""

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

    def arrays(self) -> dict[str, np.ndarray]:
        """Decoded images: uint8 (H, W, 3) RGB, float32 (H, W) depth in metres."""
        return {
            "rgb_forward": decode_png(self.rgb_forward),
            "rgb_tilted": decode_png(self.rgb_tilted),
            "depth": decode_png(self.depth).astype(np.float32) / 65535.0 * self.depth_max_m,
            "predicted_depth": decode_png(self.predicted_depth).astype(np.float32) / 65535.0 * self.depth_max_m,
        }


@dataclass(frozen=True)
class ExposureReply(Message):
    """What the request's observers see of the path (``terrains.exposure``)."""

    share: float | None
    """Share of the path's length seen by at least one observer, 0..1; ``None`` without a path."""
    mean_observers: float | None
    """Length-weighted mean number of observers that see the path; ``None`` without a path."""


@dataclass(frozen=True)
class PlanRepairs(Message):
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


@dataclass(frozen=True)
class PlanProgress(Message):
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


@dataclass(frozen=True)
class PlanReply(Message):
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


@dataclass(frozen=True)
class Health(Message):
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


@dataclass(frozen=True)
class FlightStarted(Message):
    """Reply to a flight request: where to listen."""

    vehicle_id: str
    """Identifies the vehicle in the key expressions below."""
    pose_key: str
    """Key expression of its :class:`VehiclePose` publications."""
    plan_key: str
    """Key expression of its :class:`VehiclePlan` publications."""


@dataclass(frozen=True)
class VehiclePose(Message):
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
    """On the last pose: ``reached goal`` or why the flight stopped."""


@dataclass(frozen=True)
class VehiclePlan(Message):
    """Published on ``<prefix>/vehicle/<id>/plan`` each time the vehicle (re-)plans."""

    vehicle_id: str
    """The flying vehicle."""
    seq: int
    """0, 1, 2, ... per vehicle."""
    t: float
    """Simulated seconds since take-off when the plan was made."""
    plan: PlanReply
    """The plan, as ``noe/plan`` would have returned it."""


@dataclass(frozen=True)
class TerrainReply(Message):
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

    @classmethod
    def of(cls, emap: ElevationMap, terrain_id: str, train_rects: Any, unseen_rects: Any) -> TerrainReply:
        raw = np.ascontiguousarray(emap.elevations, dtype="<f4").tobytes()
        return cls(terrain_id, emap.resolution_m, list(emap.shape), base64.b64encode(zlib.compress(raw, 6)).decode(),
                   [list(map(float, r)) for r in train_rects], [list(map(float, r)) for r in unseen_rects])

    def elevation_map(self) -> ElevationMap:
        raw = zlib.decompress(base64.b64decode(self.elevations_zlib_b64))
        grid = np.frombuffer(raw, dtype="<f4").reshape(self.shape)
        return ElevationMap(grid.astype(np.float32), self.resolution_m)


# -- images -------------------------------------------------------------------------------------


def encode_png(image: np.ndarray) -> str:
    """Base64 PNG of a uint8 (H, W, 3) RGB or a uint16 (H, W) grey image."""
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG")
    return base64.b64encode(buffer.getvalue()).decode()


def decode_png(data: str) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(base64.b64decode(data))))


def encode_depth_png(depth_m: np.ndarray, depth_max_m: float) -> str:
    """Depth in metres as the 16-bit PNG that :class:`PlanImages` documents."""
    scaled = np.clip(np.asarray(depth_m, dtype=np.float64) / depth_max_m, 0.0, 1.0) * 65535.0
    return encode_png(np.round(scaled).astype(np.uint16))


# -- validation ---------------------------------------------------------------------------------

def json_depth(payload: bytes | str, limit: int) -> int:
    """Nesting depth of arrays and objects in ``payload``, strings skipped, without parsing it.

    Vectorised (a 64 KB payload of brackets takes well under a millisecond): a quote opens or
    closes a string unless an odd run of backslashes precedes it; brackets count outside strings.
    Exact for valid JSON; on invalid JSON it bounds the depth of the valid prefix, which is all
    ``json.loads`` descends into before it gives up. Payloads with at most ``limit`` brackets in
    all are answered from that count alone.
    """
    raw = payload.encode("utf-8", "surrogatepass") if isinstance(payload, str) else bytes(payload)
    brackets = raw.count(b"[") + raw.count(b"{")
    if brackets <= limit:
        return brackets
    data = np.frombuffer(raw, dtype=np.uint8)
    index = np.arange(len(data))
    last_other = np.maximum.accumulate(np.where(data == 0x5C, -1, index))  # last non-backslash up to i
    backslashes_before = np.concatenate([[0], index[:-1] - last_other[:-1]])
    quotes = (data == 0x22) & (backslashes_before % 2 == 0)
    outside = np.cumsum(quotes) % 2 == 0
    opens = (data == 0x5B) | (data == 0x7B)
    closes = (data == 0x5D) | (data == 0x7D)
    step = (opens.astype(np.int32) - closes) * outside
    return int(np.cumsum(step).max(initial=0))


def check_bounds(message: Message, path: str = "") -> None:
    """Every bounded field of ``message`` (and of the messages inside it) within its bound; raises
    :class:`MessageError` naming the field. ``from_dict`` runs it; the service runs it again on
    requests built in Python, which skip decoding."""
    for name, bound in _bounds(type(message)):
        value = getattr(message, name)
        where = f"{path}.{name}" if path else name
        if value is not None:
            bound.check(value, where)
    for f in fields(message):  # type: ignore[arg-type]
        value = getattr(message, f.name)
        where = f"{path}.{f.name}" if path else f.name
        if isinstance(value, Message):
            check_bounds(value, where)
        elif isinstance(value, list):
            for i, item in enumerate(value):
                if isinstance(item, Message):
                    check_bounds(item, f"{where}[{i}]")


_HINTS: dict[tuple[type, bool], dict[str, Any]] = {}
"""``typing.get_type_hints`` per message class, read once: it is slow (0.5 ms for ``PlanReply``, which
a client would otherwise pay on every reply)."""
_BOUNDS: dict[type, tuple[tuple[str, Bound], ...]] = {}
"""Per message class, its bounded fields."""


def _type_hints(cls: type, include_extras: bool = False) -> dict[str, Any]:
    key = (cls, include_extras)
    if key not in _HINTS:
        _HINTS[key] = typing.get_type_hints(cls, include_extras=include_extras)
    return _HINTS[key]


def _bounds(cls: type) -> tuple[tuple[str, Bound], ...]:
    """(field, bound) of every field of ``cls`` whose annotation declares one."""
    if cls not in _BOUNDS:
        hints = _type_hints(cls, include_extras=True)
        _BOUNDS[cls] = tuple((name, bound) for name, tp in hints.items() if (bound := field_bound(tp)) is not None)
    return _BOUNDS[cls]


def field_bound(tp: Any) -> Bound | None:
    """The bound an annotation declares (inside ``Optional`` too), or ``None``."""
    if typing.get_origin(tp) in (Union, types.UnionType):
        inner = [a for a in typing.get_args(tp) if a is not type(None)]
        return field_bound(inner[0]) if len(inner) == 1 else None
    if typing.get_origin(tp) is Annotated:
        return next((m for m in tp.__metadata__ if isinstance(m, (Range, MaxLength))), None)
    return None


def _decode_dataclass(cls: type[M], raw: Any, path: str) -> M:
    where = path or cls.__name__
    if not isinstance(raw, dict):
        raise MessageError(f"{where} must be a JSON object, got {_short(raw)}")
    hints = _type_hints(cls)
    known = {f.name for f in fields(cls)}  # type: ignore[arg-type]  # cls is a dataclass (see Message)
    unknown = sorted(set(raw) - known)
    if unknown:
        raise MessageError(f"{where}: unknown field {_short(unknown[0])} (expected {', '.join(sorted(known))})")
    values = {}
    for f in fields(cls):  # type: ignore[arg-type]  # cls is a dataclass (see Message)
        name = f"{path}.{f.name}" if path else f.name
        if f.name not in raw:
            if f.default is MISSING and f.default_factory is MISSING:
                raise MessageError(f"missing field {name!r}")
            continue
        values[f.name] = _decode(hints[f.name], raw[f.name], name)
    return cls(**values)


def _decode(tp: Any, value: Any, name: str) -> Any:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _decode(inner, value, name)
    if origin is Literal:
        if not isinstance(value, (str, int, float, bool)) or value not in args:
            raise MessageError(f"{name} must be one of {', '.join(map(repr, args))}, got {_short(value)}")
        return value
    if origin is list:
        if not isinstance(value, list):
            raise MessageError(f"{name} must be a list, got {_short(value)}")
        if args[0] is float and all(type(v) is float and math.isfinite(v) for v in value):
            return list(value)  # a path's coordinates, all valid: checked at once
        return [_decode(args[0], v, f"{name}[{i}]") for i, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            raise MessageError(f"{name} must be an object, got {_short(value)}")
        return {str(k): _decode(args[1], v, f"{name}.{_short(k)}") for k, v in value.items()}
    if isinstance(tp, type) and issubclass(tp, Message):
        return _decode_dataclass(tp, value, name)
    return _decode_scalar(tp, value, name)


def _decode_scalar(tp: Any, value: Any, name: str) -> Any:
    if tp is bool:
        if not isinstance(value, bool):
            raise MessageError(f"{name} must be true or false, got {_short(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise MessageError(f"{name} must be an integer, got {_short(value)}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise MessageError(f"{name} must be a finite number, got {_short(value)}")
        try:
            number = float(value)
        except OverflowError:  # an integer beyond float range
            number = math.inf
        if not math.isfinite(number):
            raise MessageError(f"{name} must be a finite number, got {_short(value)}")
        return number
    if tp is str:
        if not isinstance(value, str):
            raise MessageError(f"{name} must be a string, got {_short(value)}")
        return value
    raise TypeError(f"schema type {tp!r} of {name} is not supported")


def _short(value: Any) -> str:
    """A bad value as an error message shows it: short, whatever it is."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 100:
        return f"an integer of about {value.bit_length() * math.log10(2):.0f} digits"
    return _clip(repr(value), 40)


def _clip(text: str, limit: int) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."
