"""The wire schema: round trips, and a clear error naming the field for every bad payload."""

from __future__ import annotations

import json
import re

import msgspec
import numpy as np
import pytest

from server.images import decode_images, encode_depth_png, encode_png
from server.messages import (
    API_VERSION,
    MAX_REQUEST_BYTES,
    REPLIES,
    REQUESTS,
    ErrorReply,
    FlightRequest,
    GoalPoint,
    Health,
    MessageError,
    PlanImages,
    PlanReply,
    PlanRequest,
    StartPose,
    TerrainReply,
    VehiclePlan,
    VehiclePose,
    check_bounds,
)
from terrains import ElevationMap


def test_plan_request_round_trip_and_defaults() -> None:
    raw = b'{"planner": "ours", "start": {"x": 1, "y": 2}, "goal": {"x": 3, "y": 4, "z": 50.5}}'
    request = PlanRequest.from_json(raw)
    assert request == PlanRequest("ours", StartPose(1.0, 2.0), GoalPoint(3.0, 4.0, 50.5))
    assert request.timeout_s is None and request.include_images is False
    assert PlanRequest.from_json(request.to_json()) == request
    assert request.observers is None
    with_observers = PlanRequest.from_json(raw[:-1] + b', "observers": [{"x": 5, "y": 6}, {"x": 7, "y": 8, '
                                           b'"height_m": 10, "range_m": 300}]}')
    assert with_observers.observers[0].height_m == 2.0 and with_observers.observers[0].range_m is None
    assert with_observers.observers[1].range_m == 300.0
    assert PlanRequest.from_json(with_observers.to_json()) == with_observers


@pytest.mark.parametrize(("payload", "expected"), [
    (b"", "empty payload"),
    (b"{not json", "malformed JSON"),
    (b"[1, 2]", "must be a JSON object"),
    (b'{"planner": "rrt", "start": {"x": 1, "y": 2}, "goal": {"x": 3, "y": 4}}', "planner must be one of"),
    (b'{"planner": "bc", "start": {"x": NaN, "y": 2}, "goal": {"x": 3, "y": 4}}', "start.x must be a finite"),
    (b'{"planner": "bc", "start": {"x": 1, "y": "2"}, "goal": {"x": 3, "y": 4}}', "start.y must be a finite"),
    (b'{"planner": "bc", "start": {"x": 1, "y": 2}, "goal": {"x": 3, "y": 4, "z": Infinity}}', "goal.z"),
    (b'{"planner": "bc", "start": {"x": 1, "y": 2}}', "missing field 'goal'"),
    (b'{"planner": "bc", "start": {"x": 1, "y": 2}, "goal": {"x": 3, "y": 4}, "speed": 2}', "unknown field 'speed'"),
    (b'{"planner": "bc", "start": {"x": 1, "y": 2}, "goal": {"x": 3, "y": 4}, "include_images": 1}',
     "include_images must be true or false"),
    (b'{"planner": "bc", "start": [1, 2], "goal": {"x": 3, "y": 4}}', "start must be a JSON object"),
    (b'{"planner": "bc", "start": {"x": 1, "y": 2}, "goal": {"x": 3, "y": 4}, "observers": {"x": 1}}',
     "observers must be a list"),
    (b'{"planner": "bc", "start": {"x": 1, "y": 2}, "goal": {"x": 3, "y": 4}, "observers": [{"x": 1, "y": NaN}]}',
     "observers\\[0\\].y must be a finite"),
])
def test_bad_requests_name_the_field(payload: bytes, expected: str) -> None:
    with pytest.raises(MessageError, match=expected):
        PlanRequest.from_json(payload, max_bytes=MAX_REQUEST_BYTES)


def test_oversized_payload_is_refused_before_parsing() -> None:
    big = json.dumps({"planner": "bc", "start": {"x": 1, "y": 2}, "goal": {"x": 3, "y": 4},
                      "pad": "x" * MAX_REQUEST_BYTES}).encode()
    with pytest.raises(MessageError, match="exceeds the limit"):
        PlanRequest.from_json(big, max_bytes=MAX_REQUEST_BYTES)


def test_replies_round_trip() -> None:
    reply = PlanReply("abc", "ours", True, [[0.0, 0.0, 10.0], [10.0, 0.0, 11.0]], 10.05, 10.5, 4.0, 0.02,
                      modes=[[[1.0, 2.0, 3.0]]], mode_costs=[0.1], chosen_mode=0)
    assert PlanReply.from_json(reply.to_json()) == reply
    pose = VehiclePose("v1", 3, 0.15, [1.0, 2.0, 3.0], [1.0, 0.0, 0.0, 0.0])
    assert VehiclePose.from_json(pose.to_json()) == pose
    plan = VehiclePlan("v1", 0, 0.0, reply)
    assert VehiclePlan.from_json(plan.to_json()) == plan
    health = Health("0.1.0", ["expert"], {"ours": "no checkpoint"}, "abcd", [120.0, 120.0], "noe", 0, 1.0)
    assert Health.from_json(health.to_json()) == health
    flight = FlightRequest("expert", StartPose(1, 2, yaw=0.5), GoalPoint(50, 60), time_scale=10.0)
    assert FlightRequest.from_json(flight.to_json()) == flight


@pytest.mark.parametrize(("bad", "expected"), [
    ("NaN", "waypoints[1][2] must be a finite number, got NaN"),
    ("-Infinity", "waypoints[1][2] must be a finite number, got -Infinity"),
    ("true", "waypoints[1][2] must be a finite number, got True"),
    ('"1"', "waypoints[1][2] must be a finite number, got '1'"),
])
def test_a_bad_number_deep_in_a_list_is_named_where_it_is(bad: str, expected: str) -> None:
    """One bad element of a reply's coordinates gets its own place in the error (NaN and Infinity,
    which are not JSON, too), and integers among floats still decode as floats."""
    raw = json.loads(PlanReply("abc", "ours", True, [[0.0, 0.0, 10.0], [10.0, 0.0, 11.0]], 10.05, 10.5, 4.0,
                               0.02).to_json())
    raw["waypoints"][1][0] = 10  # an integer where floats are
    decoded = PlanReply.from_dict(raw)
    assert decoded.waypoints == [[0.0, 0.0, 10.0], [10.0, 0.0, 11.0]] and type(decoded.waypoints[1][0]) is float
    assert PlanReply.from_json(json.dumps(raw)) == decoded
    raw["waypoints"][1][2] = "__BAD__"
    with pytest.raises(MessageError, match=re.escape(expected)):
        PlanReply.from_json(json.dumps(raw).replace('"__BAD__"', bad))


def test_infeasible_reply_allows_null_metrics() -> None:
    reply = PlanReply.from_dict({"request_id": "r", "planner": "expert", "feasible": False, "waypoints": [],
                                 "length_m": 0.0, "mean_z_m": None, "min_clearance_m": None,
                                 "planning_time_s": 1.0, "reason": "no path"})
    assert reply.mean_z_m is None and reply.reason == "no path"


def test_terrain_reply_rebuilds_the_grid(small_terrain: ElevationMap) -> None:
    reply = TerrainReply.of(small_terrain, "id", [(0, 0, 60, 60)], [(60, 0, 120, 60), (0, 60, 120, 120)])
    back = TerrainReply.from_json(reply.to_json())
    assert np.array_equal(back.elevation_map().elevations, small_terrain.elevations)
    assert back.elevation_map().resolution_m == small_terrain.resolution_m
    assert back.unseen_rects[1] == [0.0, 60.0, 120.0, 120.0]


def test_images_decode_to_what_was_encoded() -> None:
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (8, 12, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 900.0, (8, 12)).astype(np.float32)
    images = PlanImages(encode_png(rgb), encode_png(rgb[::-1].copy()), encode_depth_png(depth, 1000.0),
                        encode_depth_png(np.full((8, 12), 2000.0), 1000.0), 1000.0)
    arrays = decode_images(PlanImages.from_json(images.to_json()))
    assert np.array_equal(arrays["rgb_forward"], rgb)
    assert np.array_equal(arrays["rgb_tilted"], rgb[::-1])
    assert np.abs(arrays["depth"] - depth).max() < 1000.0 / 65535
    assert np.allclose(arrays["predicted_depth"], 1000.0)  # clipped at the far plane


# -- bounds and limits before any work -----------------------------------------------------------


def _fields(node, prefix: str = ""):
    """(dotted name, msgspec type) of every field of a message and of the messages (and lists of them) in it."""
    for field in node.fields:
        tp = field.type
        if isinstance(tp, msgspec.inspect.UnionType):
            (tp,) = [t for t in tp.types if not isinstance(t, msgspec.inspect.NoneType)]
        yield f"{prefix}{field.name}", tp
        inner = tp.item_type if isinstance(tp, msgspec.inspect.ListType) else tp
        if isinstance(inner, msgspec.inspect.StructType):
            yield from _fields(inner, f"{prefix}{field.name}.")


def _bounded(tp) -> bool:
    if isinstance(tp, (msgspec.inspect.FloatType, msgspec.inspect.IntType)):
        return (tp.ge is not None or tp.gt is not None) and (tp.le is not None or tp.lt is not None)
    if isinstance(tp, (msgspec.inspect.StrType, msgspec.inspect.ListType)):
        return tp.max_length is not None
    return isinstance(tp, (msgspec.inspect.BoolType, msgspec.inspect.LiteralType, msgspec.inspect.StructType))


def test_every_number_string_and_list_of_a_request_is_bounded() -> None:
    """A new request field (mode, guard, observers, ...) must declare its bound to pass: numbers
    on both sides, strings and lists a length; anything else is a choice, a flag or a message."""
    fields = {name: tp for cls in REQUESTS for name, tp in _fields(msgspec.inspect.type_info(cls))}
    assert {"start.x", "goal.z", "rate_hz", "observers", "observers.range_m", "request_id"} <= set(fields)
    unbounded = [name for name, tp in fields.items() if not _bounded(tp)]
    assert not unbounded, f"request fields without a bound: {unbounded}"
    assert fields["timeout_s"].le == 600 and fields["observers"].max_length == 16


@pytest.mark.parametrize(("payload", "expected"), [
    (b'{"planner": "bc", "start": {"x": 1e308, "y": 2}, "goal": {"x": 3, "y": 4}}', "start.x must be in"),
    (b'{"planner": "bc", "start": {"x": 1, "y": 2}, "goal": {"x": 3, "y": 4, "z": -1e308}}', "goal.z must be in"),
    (b'{"planner": "bc", "start": {"x": 1e999, "y": 2}, "goal": {"x": 3, "y": 4}}', "start.x must be a finite"),
    (b'{"planner": "bc", "start": {"x": ' + b"9" * 400 + b', "y": 2}, "goal": {"x": 3, "y": 4}}',
     "start.x must be a finite number in [-10000000000, 10000000000]"),
    (b'{"planner": "bc", "start": {"x": ' + b"9" * 5000 + b', "y": 2}, "goal": {"x": 3, "y": 4}}',
     "start.x must be a finite number in ["),
    (b'{"planner": "bc", "start": {"x": 1, "y": 2}, "goal": {"x": 3, "y": 4}, "seed": -1}', "seed must be in [0, "),
    (b'{"planner": "bc", "start": {"x": 1, "y": 2}, "goal": {"x": 3, "y": 4}, "seed": ' + b"9" * 40 + b"}",
     "seed must be in [0, 2147483647]"),
    (b'{"planner": "bc", "start": {"x": 1, "y": 2}, "goal": {"x": 3, "y": 4}, "timeout_s": 0}',
     "timeout_s must be in (0, 600], got 0"),
    (b'{"planner": "bc", "start": {"x": 1, "y": 2, "yaw": 9}, "goal": {"x": 3, "y": 4}}', "start.yaw must be in"),
    (b"[" * 17 + b"]" * 17, "PlanRequest must be a JSON object, got [[[["),
    (b"[" * 100_000, "exceeds the limit"),
    (b"[" * 60_000, "PlanRequest must be a JSON object, got a list"),  # not JSON: no value to show
    (b'{"planner": "bc", "start": ' + b'{"a": ' * 20 + b"1" + b"}" * 20 + b"}", "start: unknown field 'a'"),
    (b'{"planner": "bc", "start": {"x": 1, "y": 2}, "goal": {"x": 3, "y": 4}, "observers": ' + b"[" * 30_000
     + b"]" * 30_000 + b"}", "observers[0] must be a JSON object, got a list"),
    (b'{"planner": "bc", "start": {"x": 1, "y": 2}, "goal": {"x": 3, "y": 4}, "request_id": "a b"}',
     "request_id must match ^[A-Za-z0-9_-]{1,64}$, got 'a b'"),
    (b'{"planner": "bc", "start": {"x": 1, "y": 2}, "goal": {"x": 3, "y": 4}, "seed": 1.5}',
     "seed must be an integer, got 1.5"),
    (b'{"planner": ["bc"], "start": {"x": 1, "y": 2}, "goal": {"x": 3, "y": 4}}', "planner must be one of"),
    (b'\xff\xfe{"planner": 1}', "malformed JSON"),
])
def test_out_of_bounds_and_pathological_payloads_are_refused_clearly(payload: bytes, expected: str) -> None:
    with pytest.raises(MessageError) as info:
        PlanRequest.from_json(payload, max_bytes=MAX_REQUEST_BYTES)
    assert expected in str(info.value)
    assert len(str(info.value)) < 300 and "\n" not in str(info.value)


def test_a_huge_key_or_value_is_not_echoed_back() -> None:
    payload = json.dumps({"planner": "x" * 60_000, "start": {"x": 1, "y": 2}, "goal": {"x": 3, "y": 4}}).encode()
    with pytest.raises(MessageError, match="planner must be one of") as info:
        PlanRequest.from_json(payload, max_bytes=MAX_REQUEST_BYTES)
    assert len(str(info.value)) < 200
    payload = json.dumps({"k" * 60_000: 1, "planner": "bc"}).encode()
    with pytest.raises(MessageError, match="unknown field") as info:
        PlanRequest.from_json(payload, max_bytes=MAX_REQUEST_BYTES)
    assert len(str(info.value)) < 200


def test_flight_rates_are_bounded_by_the_schema() -> None:
    """Floors too: a crawl at 1 mm/s, a pose every 1000 s or a replay a million times slower than
    real time would hold a flight slot for hours and build millions of poses."""
    base = {"planner": "ours", "start": {"x": 1, "y": 2}, "goal": {"x": 30, "y": 40}}
    for field, value, bound in (("rate_hz", 0, "[1, 200]"), ("rate_hz", 201, "[1, 200]"), ("rate_hz", 1e-3, "[1, 200]"),
                                ("time_scale", 1e308, "[0.1, 100]"), ("time_scale", 1e-6, "[0.1, 100]"),
                                ("speed_mps", -1, "[0.5, 100]"), ("speed_mps", 1e-3, "[0.5, 100]")):
        with pytest.raises(MessageError, match=re.escape(f"{field} must be in {bound}, got {value}")):
            FlightRequest.from_json(json.dumps({**base, field: value}), max_bytes=MAX_REQUEST_BYTES)
    slowest = FlightRequest.from_json(json.dumps({**base, "speed_mps": 0.5, "rate_hz": 1, "time_scale": 0.1}))
    assert (slowest.speed_mps, slowest.rate_hz, slowest.time_scale) == (0.5, 1.0, 0.1)


def test_replies_ignore_unknown_fields_and_deep_nesting_is_an_error() -> None:
    """A client reads a newer server's replies (fields it does not know are skipped), and a skipped
    value nested 30,000 deep is a clear error, not a crash (msgspec bounds its recursion)."""
    health = Health("0.1.0", ["expert"], {}, "abcd", [120.0, 120.0], "noe", 0, 1.0)
    raw = health.to_json()
    assert Health.from_json(raw[:-1] + b', "wind": {"east_mps": 1}}') == health
    with pytest.raises(MessageError, match="nested too deeply"):
        Health.from_json(raw[:-1] + b', "deep": ' + b"[" * 30_000 + b"]" * 30_000 + b"}")


def test_every_reply_carries_the_api_version() -> None:
    replies = [PlanReply("abc", "ours", True, [], 0.0, None, None, 0.0),
               Health("0.1.0", ["expert"], {}, "abcd", [120.0, 120.0], "noe", 0, 1.0), ErrorReply("bad")]
    assert {cls.__name__ for cls in REPLIES} == {"PlanReply", "Health", "TerrainReply", "FlightStarted", "ErrorReply"}
    for cls in REPLIES:
        assert any(f.name == "api_version" and f.default == API_VERSION for f in msgspec.structs.fields(cls)), cls
    for reply in replies:
        assert json.loads(reply.to_json())["api_version"] == API_VERSION


def test_check_bounds_checks_a_request_built_in_python() -> None:
    check_bounds(PlanRequest("ours", StartPose(np.float64(1.0), 2), GoalPoint(3.0, 4.0), seed=np.int64(3)))
    for request, expected in [
        (PlanRequest("ours", StartPose(1e308, 20.0), GoalPoint(90.0, 90.0)), "start.x must be in"),
        (PlanRequest("ours", StartPose(1.0, float("nan")), GoalPoint(90.0, 90.0)), "start.y must be in"),
        (FlightRequest("bc", StartPose(1.0, 2.0), GoalPoint(9.0, 9.0), rate_hz=0.0), "rate_hz must be in [1, "),
        (PlanRequest("ours", StartPose(1.0, 2.0), GoalPoint(9.0, 9.0), guard="maps"), "guard must be one of"),  # type: ignore[arg-type]
    ]:
        with pytest.raises(MessageError, match=re.escape(expected)):
            check_bounds(request)


def test_numpy_scalars_encode_as_numbers() -> None:
    reply = PlanReply("abc", "ours", True, [[np.float64(0.5), 1.0, np.float32(2.0)]], np.float64(1.0), None, None,
                      0.02, plans=np.int64(3))
    back = PlanReply.from_json(reply.to_json())
    assert back.waypoints == [[0.5, 1.0, 2.0]] and back.plans == 3 and back.length_m == 1.0
