"""The HTTP interface with urllib: same schema as zenoh, status codes for errors, metrics."""

from __future__ import annotations

import json
import socket
import time
import urllib.error
import urllib.request

import numpy as np
import pytest

from server.messages import ErrorReply, GoalPoint, Health, PlanReply, PlanRequest, StartPose, TerrainReply
from terrains import Observer, path_exposure


@pytest.fixture(scope="module")
def http(service):
    from server.http_transport import HttpServer

    server = HttpServer(service, "127.0.0.1", 0)
    yield server
    server.close()


def _call(url: str, body: bytes | None = None, method: str | None = None) -> tuple[int, bytes, str]:
    request = urllib.request.Request(url, data=body, method=method)
    try:
        with urllib.request.urlopen(request, timeout=30) as response:
            return response.status, response.read(), response.headers["Content-Type"]
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read(), exc.headers["Content-Type"]


def test_healthz(http) -> None:
    status, body, content_type = _call(f"{http.url}/healthz")
    assert status == 200 and content_type == "application/json"
    assert Health.from_json(body).planners == ["expert", "bc", "ours"]


def test_post_plan_and_metrics_count_it(http) -> None:
    before = json.loads(_call(f"{http.url}/metrics")[1]).get("ours", {}).get("requests", 0)
    body = b'{"planner": "ours", "start": {"x": 20, "y": 20}, "goal": {"x": 90, "y": 90}, "mode": "single"}'
    status, raw, _ = _call(f"{http.url}/plan", body)
    assert status == 200
    reply = PlanReply.from_json(raw)
    assert reply.planner == "ours" and reply.mode == "single" and reply.guard == "map"
    metrics = json.loads(_call(f"{http.url}/metrics")[1])
    assert metrics["ours"]["requests"] == before + 1
    assert 0 < metrics["ours"]["p50_ms"] <= metrics["ours"]["p99_ms"]
    status, text, content_type = _call(f"{http.url}/metrics?format=prometheus")
    assert status == 200 and content_type.startswith("text/plain")
    assert 'noe_plan_requests_total{planner="ours",outcome="ok"}' in text.decode()


def test_post_plan_with_observers_replies_with_exposure(http, small_terrain) -> None:
    body = (b'{"planner": "bc", "start": {"x": 20, "y": 20}, "goal": {"x": 90, "y": 90}, '
            b'"observers": [{"x": 60, "y": 60, "height_m": 30}]}')
    status, raw, _ = _call(f"{http.url}/plan", body)
    assert status == 200
    reply = json.loads(raw)
    expected = path_exposure(reply["waypoints"], small_terrain, [Observer(60.0, 60.0, 30.0)])
    assert 0 < reply["exposure"]["share"] == pytest.approx(expected.share, abs=1e-6)
    assert reply["exposure"]["mean_observers"] == pytest.approx(expected.mean_observers, abs=1e-6)


@pytest.mark.parametrize(("path", "body", "method", "status", "expected"), [
    ("/plan", b"{oops", None, 400, "malformed JSON"),
    ("/plan", b'{"planner": "ours", "start": {"x": 1e9, "y": 2}, "goal": {"x": 3, "y": 4}}', None, 400,
     "outside the map"),
    ("/plan", b'{"planner": "x", "start": {"x": 1, "y": 2}, "goal": {"x": 3, "y": 4}}', None, 400,
     "planner must be one of"),
    ("/plan", b"x" * 70_000, None, 413, "exceeds the limit"),
    ("/plan", b'{"planner": "ours", "start": {"x": 1, "y": 2}, "goal": {"x": 30, "y": 40}, '
     b'"observers": [{"x": -1, "y": 2}]}', None, 400, "outside the map"),
    ("/plan", None, "GET", 405, "use POST"),
    ("/nowhere", None, "GET", 404, "no route"),
    ("/metrics?format=xml", None, "GET", 400, "format must be"),
])
def test_errors_have_status_codes(http, path: str, body: bytes | None, method: str | None, status: int,
                                  expected: str) -> None:
    got, raw, content_type = _call(f"{http.url}{path}", body, method)
    assert got == status and content_type == "application/json"
    assert expected in ErrorReply.from_json(raw).error
    assert _call(f"{http.url}/healthz")[0] == 200  # the server lives on


def test_sixteen_concurrent_clients_each_get_the_answer_to_their_own_request(http) -> None:
    """Sixteen plans at once towards sixteen goals: each reply starts at the start, faces its own goal
    (the policy renders facing it), and carries its own request id."""
    import concurrent.futures as cf

    goals = [(30.0 + 5 * (k % 4) * 4, 60.0 + 10 * (k // 4)) for k in range(16)]

    def ask(goal: tuple[float, float]) -> tuple[int, bytes]:
        body = PlanRequest("ours", StartPose(20.0, 20.0), GoalPoint(*goal)).to_json()
        status, raw, _ = _call(f"{http.url}/plan", body)
        return status, raw

    with cf.ThreadPoolExecutor(16) as pool:
        answers = list(pool.map(ask, goals))
    assert [status for status, _ in answers] == [200] * 16
    replies = [PlanReply.from_json(raw) for _, raw in answers]
    for goal, reply in zip(goals, replies, strict=True):
        heading = np.arctan2(goal[1] - 20.0, goal[0] - 20.0)
        w, x, y, z = reply.quaternions_wxyz[0]
        assert np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)) == pytest.approx(heading, abs=1e-5)
        assert reply.waypoints[0][:2] == pytest.approx([20.0, 20.0])
    assert len({r.request_id for r in replies}) == 16


def test_get_terrain_is_the_served_grid(http, small_terrain) -> None:
    status, raw, content_type = _call(f"{http.url}/terrain")
    assert status == 200 and content_type == "application/json"
    reply = TerrainReply.from_json(raw)
    assert np.array_equal(reply.elevation_map().elevations, small_terrain.elevations)
    assert reply.elevation_map().resolution_m == small_terrain.resolution_m


def _raw(http, data: bytes, read: bool = True) -> bytes:
    with socket.create_connection((http.host, http.port), timeout=30) as sock:
        sock.sendall(data)
        if not read:
            return b""
        chunks = []
        while chunk := sock.recv(65536):
            chunks.append(chunk)
        return b"".join(chunks)


@pytest.mark.parametrize("length", [b"ten", b"-5x", b"1e3"])
def test_a_content_length_that_is_not_an_integer_is_a_400(http, length: bytes) -> None:
    answer = _raw(http, b"POST /plan HTTP/1.1\r\nHost: x\r\nContent-Length: " + length + b"\r\n\r\n{}")
    head, _, body = answer.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 400")
    assert ErrorReply.from_json(body).error == "Content-Length must be an integer"
    assert _call(f"{http.url}/healthz")[0] == 200


def test_clients_that_go_away_cost_nothing(http, service) -> None:
    """One hangs up halfway through its body, one right after sending an expert request: the server
    answers the next client as before (and counts the abandoned plan)."""
    before = json.loads(_call(f"{http.url}/metrics")[1]).get("expert", {}).get("requests", 0)
    _raw(http, b"POST /plan HTTP/1.1\r\nHost: x\r\nContent-Length: 500\r\n\r\n{\"planner\": \"ou", read=False)
    expert = PlanRequest("expert", StartPose(20.0, 20.0), GoalPoint(70.0, 40.0), timeout_s=0.5).to_json()
    _raw(http, b"POST /plan HTTP/1.1\r\nHost: x\r\nContent-Length: %d\r\n\r\n" % len(expert) + expert, read=False)
    status, raw, _ = _call(f"{http.url}/plan", b'{"planner": "bc", "start": {"x": 20, "y": 20}, '
                                                b'"goal": {"x": 90, "y": 90}}')
    assert status == 200 and PlanReply.from_json(raw).planner == "bc"
    deadline = time.monotonic() + 30
    while json.loads(_call(f"{http.url}/metrics")[1]).get("expert", {}).get("requests", 0) == before:
        assert time.monotonic() < deadline, "the abandoned expert plan was never finished"
        time.sleep(0.2)
    assert _call(f"{http.url}/healthz")[0] == 200


def test_raw_path_under_the_terrain_is_infeasible_over_http(http, small_terrain) -> None:
    """The untrained policy's level prior from (20, 20) runs into the hill at (36, 48): HTTP says so too."""
    from models.path import path_metrics

    body = (b'{"planner": "bc", "start": {"x": 20, "y": 20}, "goal": {"x": 90, "y": 90}, "mode": "single", '
            b'"guard": "none"}')
    status, raw, _ = _call(f"{http.url}/plan", body)
    assert status == 200
    reply = PlanReply.from_json(raw)
    assert path_metrics(reply.waypoints, small_terrain).min_clearance_m < 0  # checked here, apart
    assert not reply.feasible and "under the terrain" in reply.reason and "m along the path, at (" in reply.reason
    guarded = PlanReply.from_json(_call(f"{http.url}/plan", body.replace(b'"none"', b'"map"'))[1])
    assert guarded.feasible and guarded.guard == "map" and guarded.min_clearance_m > 0


def test_get_terrain_is_encoded_once_per_server(service, monkeypatch) -> None:
    from server.http_transport import HttpServer

    made: list[int] = []
    terrain = service.terrain
    monkeypatch.setattr(service, "terrain", lambda: made.append(1) or terrain())
    server = HttpServer(service, "127.0.0.1", 0)
    try:
        bodies = {_call(f"{server.url}/terrain")[1] for _ in range(3)}
    finally:
        server.close()
    assert len(bodies) == 1 and made == [1]
    assert TerrainReply.from_json(bodies.pop()).terrain_id == service.terrain_id
