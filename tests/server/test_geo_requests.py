"""Latitude and longitude on the wire: the same plan as x, y over zenoh and HTTP, places in replies, one-line errors."""

from __future__ import annotations

import json
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from server.messages import GoalPoint, Health, ObserverSpec, PlanRequest, StartPose, TerrainReply
from server.session import ServiceOptions
from terrains import ElevationMap, GeoReference

ORIGIN = (500_000.0, 4_980_000.0)


@pytest.fixture(scope="module")
def placed(small_terrain: ElevationMap) -> ElevationMap:
    """The small hills placed in UTM 33N: the same grid (and terrain id) as the checkpoints were made for."""
    return ElevationMap(small_terrain.elevations, small_terrain.resolution_m,
                        GeoReference("EPSG:32633", ORIGIN, vertical_datum="EGM96"))


@pytest.fixture(scope="module")
def geo_service(placed: ElevationMap, checkpoints: dict[str, Path]):
    from server.service import PlanningService

    with PlanningService(placed, policies=checkpoints, options=ServiceOptions(policy_workers=2)) as svc:
        yield svc


@pytest.fixture(scope="module")
def transports(geo_service, listening):
    from server.client import NoeClient
    from server.http_transport import HttpServer
    from server.session import ZenohSettings
    from server.zenoh_transport import ZenohServer

    zenoh_server, endpoint = listening(lambda e: ZenohServer(geo_service, ZenohSettings(listen=(e,), prefix="noegeo")))
    http = HttpServer(geo_service, "127.0.0.1", 0)
    with NoeClient(endpoint, prefix="noegeo") as client:
        yield client, http.url
    http.close()
    zenoh_server.close()


def post(url: str, body: dict) -> tuple[int, dict]:
    request = urllib.request.Request(f"{url}/plan", data=json.dumps(body).encode())
    try:
        with urllib.request.urlopen(request, timeout=60) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read())


def lonlat(emap: ElevationMap, x: float, y: float) -> dict[str, float]:
    lon, lat = emap.geo.to_lonlat(x, y)
    return {"lon": float(lon), "lat": float(lat)}


def test_lat_lon_requests_give_the_same_plan_over_zenoh_and_http(placed: ElevationMap, transports) -> None:
    client, url = transports
    xy = {"planner": "ours", "mode": "single", "start": {"x": 20.0, "y": 20.0}, "goal": {"x": 90.0, "y": 90.0},
          "observers": [{"x": 60.0, "y": 60.0, "height_m": 30.0}]}
    geo = {**xy, "start": lonlat(placed, 20.0, 20.0), "goal": lonlat(placed, 90.0, 90.0),
           "observers": [{**lonlat(placed, 60.0, 60.0), "height_m": 30.0}]}
    status, by_xy = post(url, xy)
    assert status == 200, by_xy
    status, by_geo_http = post(url, geo)
    assert status == 200, by_geo_http
    by_geo_zenoh = client.plan(PlanRequest.from_dict(geo)).to_dict()
    for reply in (by_geo_http, by_geo_zenoh):
        np.testing.assert_allclose(reply["waypoints"], by_xy["waypoints"], atol=1e-4)
        assert reply["exposure"]["share"] == pytest.approx(by_xy["exposure"]["share"], abs=1e-3)


def test_replies_place_each_waypoint(placed: ElevationMap, transports) -> None:
    client, _ = transports
    reply = client.plan(PlanRequest("ours", StartPose(lat=lonlat(placed, 20, 20)["lat"], lon=lonlat(placed, 20, 20)["lon"],
                                                      alt_m=placed.elevation(20.0, 20.0) + 9.0),
                                    GoalPoint(90.0, 90.0), mode="single"))
    p = np.asarray(reply.waypoints)
    assert p[0, 2] == pytest.approx(placed.elevation(20.0, 20.0) + 9.0, abs=1e-5)
    geo = np.asarray(reply.waypoints_geo)
    lon, lat = placed.geo.to_lonlat(p[:, 0], p[:, 1])
    np.testing.assert_allclose(geo[:, 0], lon, atol=1e-8)
    np.testing.assert_allclose(geo[:, 1], lat, atol=1e-8)
    np.testing.assert_allclose(geo[:, 2], p[:, 2], atol=1e-5)
    np.testing.assert_allclose(reply.agl_m, p[:, 2] - placed.elevation(p[:, 0], p[:, 1]), atol=1e-5)


def test_health_and_terrain_say_where(placed: ElevationMap, transports) -> None:
    client, url = transports
    bounds = list(placed.geo.bounds_lonlat(placed.size_m))
    with urllib.request.urlopen(f"{url}/healthz", timeout=30) as response:
        health = Health.from_json(response.read())
    for h in (health, client.health()):
        assert h.crs == "EPSG:32633" and h.bounds_lonlat == pytest.approx(bounds)
    terrain = client.terrain()
    assert terrain.crs == "EPSG:32633" and terrain.vertical_datum == "EGM96" and terrain.origin == list(ORIGIN)
    rebuilt = terrain.elevation_map()
    assert rebuilt.geo == placed.geo and rebuilt.elevations.tobytes() == placed.elevations.tobytes()
    assert TerrainReply.from_json(terrain.to_json()).bounds_lonlat == pytest.approx(bounds)


@pytest.mark.parametrize(
    ("start", "match"),
    [({"lat": 44.0, "lon": 15.0}, "outside the map"), ({"x": 20.0, "y": 20.0, "lat": 44.97}, "not both"),
     ({"lat": 44.97}, "lat, lon and optionally alt_m"), ({"z": 5.0}, "got neither"), ({"lat": 91.0, "lon": 15.0}, "lat")],
)
def test_bad_geo_points_are_one_line_errors(transports, start: dict, match: str) -> None:
    _, url = transports
    status, reply = post(url, {"planner": "ours", "start": start, "goal": {"x": 90.0, "y": 90.0}})
    assert status == 400 and match in reply["error"] and "\n" not in reply["error"], reply


def test_a_terrain_without_geo_reference_refuses_lat_lon(service) -> None:
    from server.service import RequestError

    request = PlanRequest("ours", StartPose(lat=45.0, lon=15.0), GoalPoint(90.0, 90.0))
    with pytest.raises(RequestError, match="no geo-reference"):
        service.resolve(request)
    observers = PlanRequest("ours", StartPose(20.0, 20.0), GoalPoint(90.0, 90.0),
                            observers=[ObserverSpec(lat=45.0, lon=15.0)])
    with pytest.raises(RequestError, match="observers: .*no geo-reference"):
        service.resolve(observers)
    assert service.health().crs is None and service.terrain().crs is None


def test_missions_over_zenoh_and_http(placed: ElevationMap, transports, tmp_path: Path) -> None:
    from pymavlink import mavwp

    from server.messages import MissionRequest

    client, url = transports
    plan = client.plan(PlanRequest("expert", StartPose(20.0, 20.0), GoalPoint(100.0, 95.0), timeout_s=2.0, seed=1))
    assert plan.feasible, plan.reason
    body = {"path": plan.to_dict(), "format": "wpl", "altitude": "relative"}
    by_zenoh = client.mission(MissionRequest.from_dict(body))
    request = urllib.request.Request(f"{url}/mission", data=json.dumps(body).encode())
    with urllib.request.urlopen(request, timeout=60) as response:
        by_http, media = response.read().decode(), response.headers["Content-Type"]
    assert by_http == by_zenoh and media.startswith("text/plain")
    (tmp_path / "m.waypoints").write_text(by_http)
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(tmp_path / "m.waypoints")) >= 3 and loader.wp(1).frame == 3
    wp = loader.wp(loader.count() - 1)
    x, y = placed.geo.from_lonlat(wp.y, wp.x)
    assert np.hypot(x - 100.0, y - 95.0) < 0.5  # the last waypoint is the goal
    for fmt in ("qgc", "geojson", "kml"):
        text = client.mission(MissionRequest.from_dict({**body, "format": fmt, "altitude": "amsl"}))
        assert text.startswith("{" if fmt != "kml" else "<kml")


def test_a_mission_request_names_its_vehicle(placed: ElevationMap, transports, tmp_path: Path) -> None:
    from pymavlink import mavwp

    from server.messages import MissionRequest

    client, url = transports
    high = placed.z_max + 60.0  # a level pass 60 m over the highest hill: the fixed-wing's 50-120 m band
    path = {"waypoints": [[10.0, 60.0, high], [110.0, 60.0, high]]}  # a path.json: it names no vehicle
    body = {"path": path, "format": "wpl", "vehicle": "fixed-wing"}
    by_zenoh = client.mission(MissionRequest.from_dict(body))
    request = urllib.request.Request(f"{url}/mission", data=json.dumps(body).encode())
    with urllib.request.urlopen(request, timeout=60) as response:
        assert response.read().decode() == by_zenoh
    (tmp_path / "m.waypoints").write_text(by_zenoh)
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(tmp_path / "m.waypoints")) == 3 and loader.wp(1).param2 == pytest.approx(66.67)
    refused = {"cannot be flown in the band 5-15 m": {"vehicle": None},
               "planned for vehicle 'paper', not 'fixed-wing'": {"path": {**path, "vehicle": "paper"}},
               "unknown vehicle 'glider'": {"vehicle": "glider"}}
    for match, change in refused.items():
        request = urllib.request.Request(f"{url}/mission", data=json.dumps(body | change).encode())
        with pytest.raises(urllib.error.HTTPError) as info:
            urllib.request.urlopen(request, timeout=60)
        error = json.loads(info.value.read())["error"]
        assert info.value.code == 400 and match in error and "\n" not in error, error


@pytest.mark.parametrize(
    ("change", "status", "match"),
    [({"format": "gpx"}, 400, "format"), ({"path": {"waypoints": [[1, 2, 3]]}}, 400, "at least two"),
     ({"path": {"waypoints": [[20, 20, 1], [90, 90, 1]]}}, 400, "cannot be flown in the band")],
)
def test_bad_missions_are_one_line(transports, change: dict, status: int, match: str) -> None:
    _, url = transports
    body = {"path": {"waypoints": [[20, 20, 40], [30, 30, 40]]}, "format": "qgc"} | change
    request = urllib.request.Request(f"{url}/mission", data=json.dumps(body).encode())
    with pytest.raises(urllib.error.HTTPError) as info:
        urllib.request.urlopen(request, timeout=60)
    error = json.loads(info.value.read())["error"]
    assert info.value.code == status and match in error and "\n" not in error, error


def test_a_mission_on_a_terrain_without_geo_reference_is_refused(service) -> None:
    from server.service import RequestError

    body = b'{"path": {"waypoints": [[20, 20, 40], [30, 30, 40]]}, "format": "qgc"}'
    with pytest.raises(RequestError, match="no geo-reference"):
        service.mission_payload(body)
