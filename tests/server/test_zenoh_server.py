"""The zenoh interface end to end: real sessions on loopback, the real planners, the real renderer."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from waiting import wait_for

from models.config import ExpertConfig
from models.expert.verification import verify_path
from models.flight import RolloutConfig
from models.path import path_metrics
from server.client import NoeClient, ServerError
from server.images import decode_images
from server.messages import (
    ErrorReply,
    FlightRequest,
    GoalPoint,
    ObserverSpec,
    PlanProgress,
    PlanRequest,
    StartPose,
    VehiclePlan,
    VehiclePose,
)
from terrains import ElevationLayers, ElevationMap, Observer, path_exposure
from terrains.camera import euler_from_quaternion
from terrains.polyline import arc_length, densify


def test_health_lists_every_planner(client: NoeClient, service) -> None:
    health = client.health()
    assert health.planners == ["expert", "bc", "ours"]
    assert health.missing == {}
    assert health.terrain_id == service.terrain_id
    assert health.preset == "lite"


def test_terrain_reply_is_the_served_grid(client: NoeClient, small_terrain: ElevationMap) -> None:
    reply = client.terrain()
    assert np.array_equal(reply.elevation_map().elevations, small_terrain.elevations)
    assert len(reply.train_rects) == 1 and len(reply.unseen_rects) == 2


@pytest.mark.parametrize("planner", ["bc", "ours"])
def test_policy_plan_single_unguarded_is_the_papers_plan(client: NoeClient, small_terrain: ElevationMap,
                                                         planner: str) -> None:
    """``mode: single, guard: none``: the start then the policy's N_T waypoints, the paper's protocol."""
    asked = time.perf_counter()
    reply = client.plan(PlanRequest(planner, StartPose(10.0, 110.0), GoalPoint(110.0, 110.0), include_images=True,
                                    mode="single", guard="none"))
    round_trip_s = time.perf_counter() - asked
    assert reply.planner == planner and reply.feasible, reply.reason
    assert reply.mode == "single" and reply.guard == "none" and reply.plans == 1 and not reply.reached_goal
    assert reply.repairs.plans_changed == 0 and reply.raw_waypoints == reply.waypoints
    waypoints = np.asarray(reply.waypoints)
    assert waypoints.shape == (11, 3)  # the start, then N_T = 10 waypoints
    layers_mid = float(ElevationLayers.build(small_terrain, 5.0, 15.0).middle(10.0, 110.0))
    assert waypoints[0] == pytest.approx([10.0, 110.0, layers_mid], abs=1e-3)
    modes = np.asarray(reply.modes)
    assert modes.shape == (3, 10, 3)
    assert reply.chosen_mode == int(np.argmin(reply.mode_costs))
    assert np.allclose(modes[reply.chosen_mode], waypoints[1:], atol=1e-3)
    assert reply.render_ms > 0 and reply.inference_ms > 0  # both inside the plan's time, inside the round trip
    assert reply.render_ms + reply.inference_ms <= 1e3 * reply.planning_time_s + 0.01 <= 1e3 * round_trip_s + 0.01
    images = decode_images(reply.images)
    assert images["rgb_forward"].shape == (64, 64, 3) and images["depth"].shape == (64, 64)
    assert 0 < images["depth"].min() <= images["depth"].max() <= reply.images.depth_max_m


def test_raw_path_under_the_terrain_is_infeasible_with_the_place(client: NoeClient,
                                                                 small_terrain: ElevationMap) -> None:
    """The untrained policy flies straight and level from (20, 20) into the 25 m hill at (36, 48)."""
    reply = client.plan(PlanRequest("ours", StartPose(20.0, 20.0), GoalPoint(90.0, 90.0), mode="single",
                                    guard="none"))
    assert path_metrics(np.asarray(reply.waypoints), small_terrain).min_clearance_m < 0  # checked here, apart
    assert not reply.feasible
    assert "under the terrain" in reply.reason and "m along the path, at (" in reply.reason
    along = float(reply.reason.split("under the terrain ")[1].split(" m along")[0])
    dense = densify(np.asarray(reply.waypoints), 0.05)
    arc = arc_length(dense)
    first = arc[np.argmax(dense[:, 2] <= small_terrain.elevation(dense[:, 0], dense[:, 1]))]
    assert along == pytest.approx(first, abs=0.15)


def test_guarded_rollout_reaches_the_goal_and_passes_the_check(client: NoeClient,
                                                               small_terrain: ElevationMap) -> None:
    """The same pair with the defaults (rollout, map guard): around or over the hill, to the goal."""
    reply = client.plan(PlanRequest("ours", StartPose(20.0, 20.0), GoalPoint(90.0, 90.0)))
    assert reply.mode == "rollout" and reply.guard == "map"
    assert reply.feasible and reply.reached_goal, reply.reason
    positions = np.asarray(reply.waypoints)
    assert np.linalg.norm(positions[-1] - [90.0, 90.0, positions[-1][2]]) < 1e-6
    check = verify_path(positions, small_terrain, ExpertConfig())
    assert check.safe and check.min_clearance_m > 4.0  # the band's 5 m, where the climb limit allows it
    assert check.max_curvature_per_m <= 1 / 3.0 * 1.001 and check.max_climb_rad <= 0.6 + 1e-3
    assert reply.repairs.plans == reply.plans >= 2 and reply.repairs.plans_changed >= 1
    assert reply.repairs.max_height_added_m > 5.0  # the raw plans went through the hill
    raw = np.asarray(reply.raw_waypoints)
    assert path_metrics(raw, small_terrain).min_clearance_m < 0 < path_metrics(positions, small_terrain).min_clearance_m


def test_rollout_progress_is_published(client: NoeClient) -> None:
    got: list[PlanProgress] = []
    client.subscribe_progress("ours-progress-1", got.append)
    reply = client.plan(PlanRequest("ours", StartPose(10.0, 110.0), GoalPoint(110.0, 110.0),
                                    request_id="ours-progress-1"))
    assert reply.request_id == "ours-progress-1" and reply.reached_goal
    deadline = time.monotonic() + 5.0
    while len(got) < reply.plans and time.monotonic() < deadline:
        time.sleep(0.05)
    assert [p.plans for p in got][-1] == reply.plans
    assert got[-1].remaining_m < 1e-6 and got[-1].flown_m == pytest.approx(reply.length_m, rel=1e-3)
    with pytest.raises(ServerError, match="request_id must"):
        client.plan(PlanRequest("ours", StartPose(10.0, 110.0), GoalPoint(110.0, 110.0), request_id="a/b"))


def test_expert_plan_with_a_short_budget(client: NoeClient, small_terrain: ElevationMap) -> None:
    reply = client.plan(PlanRequest("expert", StartPose(20.0, 20.0), GoalPoint(70.0, 40.0), timeout_s=1.0))
    assert reply.planner == "expert" and reply.feasible, reply.reason
    waypoints = np.asarray(reply.waypoints)
    assert np.linalg.norm(waypoints[-1, :2] - [70.0, 40.0]) < 2.5
    assert reply.min_clearance_m > 0
    assert 1.0 <= reply.planning_time_s < 10.0


@pytest.mark.parametrize("planner", ["expert", "ours"])
def test_a_request_naming_observers_gets_the_exposure_of_its_path(client: NoeClient, small_terrain: ElevationMap,
                                                                   planner: str) -> None:
    observers = [ObserverSpec(10.0, 100.0), ObserverSpec(100.0, 10.0, height_m=5.0, range_m=80.0)]
    reply = client.plan(PlanRequest(planner, StartPose(20.0, 20.0), GoalPoint(70.0, 40.0), timeout_s=1.0,
                                    observers=observers))
    assert reply.feasible, reply.reason
    expected = path_exposure(np.asarray(reply.waypoints), small_terrain,
                             [Observer(o.x, o.y, o.height_m, o.range_m) for o in observers])
    assert reply.exposure.share == pytest.approx(expected.share, abs=1e-6)
    assert reply.exposure.mean_observers == pytest.approx(expected.mean_observers, abs=1e-6)
    plain = client.plan(PlanRequest(planner, StartPose(20.0, 20.0), GoalPoint(70.0, 40.0), timeout_s=1.0))
    assert plain.exposure is None  # an old client's request: no observers, no exposure


@pytest.mark.parametrize(("request_json", "expected"), [
    (b"{oops", "malformed JSON"),
    (None, "empty payload"),
    (b'{"planner": "rrt", "start": {"x": 1, "y": 2}, "goal": {"x": 30, "y": 40}}', "planner must be one of"),
    (b'{"planner": "ours", "start": {"x": NaN, "y": 2}, "goal": {"x": 30, "y": 40}}', "start.x must be a finite"),
    (b'{"planner": "ours", "start": {"x": 500, "y": 2}, "goal": {"x": 30, "y": 40}}', "outside the map"),
    (b'{"planner": "ours", "start": {"x": 10, "y": 10}, "goal": {"x": 30, "y": 40, "z": 1}}',
     "goal.z = 1 m is under the terrain"),
    (b'{"planner": "ours", "start": {"x": 10, "y": 10}, "goal": {"x": 10.5, "y": 10}}', "nothing to plan"),
    (b'{"planner": "ours", "start": {"x": 10, "y": 10, "z": 500}, "goal": {"x": 30, "y": 40}}',
     "start.z = 500 m is above the ceiling"),
    (b'{"planner": "expert", "start": {"x": 10, "y": 10, "z": 1e308}, "goal": {"x": 30, "y": 40}}',
     "start.z must be in"),
    (b"[" * 5000, "PlanRequest must be a JSON object, got a list"),  # not JSON: no value to show
    (b'{"planner": "ours", "start": {"x": 10, "y": 10}, "goal": {"x": 30, "y": 40}, "seed": 1e3}',
     "seed must be an integer"),
    (b'{"planner": "ours", "start": {"x": 10, "y": 10}, "goal": {"x": 30, "y": 40}, "timeout_s": -1}',
     "timeout_s must be in"),
    (b'{"planner": "ours", "start": {"x": 10, "y": 10}, "goal": {"x": 30, "y": 40}, "pad": "'
     + b"x" * 70_000 + b'"}', "exceeds the limit"),
    (b'{"planner": "expert", "start": {"x": 10, "y": 10}, "goal": {"x": 30, "y": 40}, '
     b'"observers": [{"x": 5, "y": 5}, {"x": 500, "y": 5}]}', "observers: observer 1 at (500, 5) is outside the map"),
    (b'{"planner": "ours", "start": {"x": 10, "y": 10}, "goal": {"x": 30, "y": 40}, '
     b'"observers": [{"x": 5, "y": 5, "height_m": -2}]}', "under the terrain"),
    (b'{"planner": "ours", "start": {"x": 10, "y": 10}, "goal": {"x": 30, "y": 40}, '
     b'"observers": [{"x": 5, "y": 5, "range_m": 0}]}', "range_m must be positive"),
    (b'{"planner": "ours", "start": {"x": 10, "y": 10}, "goal": {"x": 30, "y": 40}, "observers": ['
     + b",".join([b'{"x": 5, "y": 5}'] * 17) + b"]}", "observers must have at most 16 items, got 17"),
    (b'{"planner": "ours", "start": {"x": 10, "y": 10}, "goal": {"x": 30, "y": 40}, '
     b'"observers": [{"x": 5}]}', "observers: observers[0] in map metres is x, y"),
])
def test_bad_requests_get_error_replies(zenoh_server, request_json: bytes | None, expected: str) -> None:
    """Raw zenoh, as a client in another language would send it; the server answers and lives on."""
    session = zenoh_server.settings.__class__(mode="client", listen=(), connect=(zenoh_server.endpoint,)).open()
    try:
        replies = list(session.get("noetest/plan", payload=request_json, timeout=10.0))
        assert len(replies) == 1 and replies[0].ok is None
        error = ErrorReply.from_json(replies[0].err.payload.to_bytes())
        assert expected in error.error and len(error.request_id) == 12
    finally:
        session.close()


def test_expert_timeout_is_an_error(client: NoeClient, service, monkeypatch: pytest.MonkeyPatch) -> None:
    import server.expert_pool as expert_pool

    monkeypatch.setattr(expert_pool, "EXPERT_GRACE_S", 0.0)  # the reply cannot come within the budget
    with pytest.raises(ServerError, match="expert timed out"):
        client.plan(PlanRequest("expert", StartPose(20.0, 20.0), GoalPoint(70.0, 40.0), timeout_s=0.3))
    assert client.health().planners[0] == "expert"  # still serving


def test_a_zenoh_client_is_its_session_or_anonymous(zenoh_server, client: NoeClient, service) -> None:
    """Per-client limits over zenoh count by the query's source id: a NoeClient's session, or one
    anonymous client for every query that carries none."""
    from server.clients import ANONYMOUS_ZENOH, EXPERT_PER_CLIENT

    request = PlanRequest("expert", StartPose(20.0, 20.0), GoalPoint(70.0, 40.0), timeout_s=0.5)
    raw = zenoh_server.settings.__class__(mode="client", listen=(), connect=(zenoh_server.endpoint,)).open()
    for name in (f"zenoh:{client._session.info.zid()}", ANONYMOUS_ZENOH):
        for _ in range(EXPERT_PER_CLIENT):
            service.expert_limit.acquire(name)
    try:
        with pytest.raises(ServerError, match=f"client zenoh:{client._session.info.zid()} has"):
            client.plan(request)
        (reply,) = raw.get("noetest/plan", payload=request.to_json(), timeout=10.0)
        assert f"client {ANONYMOUS_ZENOH} has" in ErrorReply.from_json(reply.err.payload.to_bytes()).error
        with NoeClient(zenoh_server.endpoint, prefix="noetest") as another:
            assert another.plan(request).planner == "expert"  # a session of its own: not limited
    finally:
        raw.close()
        for name in (f"zenoh:{client._session.info.zid()}", ANONYMOUS_ZENOH):
            for _ in range(EXPERT_PER_CLIENT):
                service.expert_limit.release(name)


def test_missing_planner_is_a_clear_error(small_terrain: ElevationMap, tmp_path) -> None:
    from server.service import PlanningService, RequestError

    with PlanningService(small_terrain, policies={"ours": tmp_path / "nope.pt"}) as svc:
        assert "ours" in svc.missing and "ours" not in svc.planners
        with pytest.raises(RequestError, match="planner 'ours' is not available: no checkpoint"):
            svc.plan(PlanRequest("ours", StartPose(20, 20), GoalPoint(90, 90)))


def test_the_policy_backends_plan_alike(small_terrain: ElevationMap, checkpoints, service) -> None:
    """The service's default runs the checkpoints' ONNX exports; ``policy_backend="torch"`` the checkpoints."""
    from server.service import PlanningService
    from server.session import ServiceOptions

    start, goal = np.array([20.0, 20.0, 30.0]), np.array([90.0, 85.0, 30.0])
    with PlanningService(small_terrain, policies=checkpoints,
                         options=ServiceOptions(policy_workers=1, policy_backend="torch")) as on_torch:
        assert [on_torch.runner.policies[m].backend for m in ("bc", "ours")] == ["torch", "torch"]
        assert [service.runner.policies[m].backend for m in ("bc", "ours")] == ["onnx", "onnx"]
        for method in ("bc", "ours"):
            path_torch, plan_torch, _, _ = on_torch.runner.submit_policy_plan(method, start, goal).result()
            path_onnx, plan_onnx, _, _ = service.runner.submit_policy_plan(method, start, goal).result()
            assert plan_onnx.chosen == plan_torch.chosen
            np.testing.assert_allclose(path_onnx.positions, path_torch.positions, atol=1e-4, rtol=1e-5)
    exports = {m: service.runner.policies[m].source for m in ("bc", "ours")}
    assert all(source.endswith(".onnx") for source in exports.values())
    with PlanningService(small_terrain, policies=exports, options=ServiceOptions(policy_workers=1)) as on_files:  # .onnx files given directly
        assert on_files.planners == ["expert", "bc", "ours"] and not on_files.missing
        path_file, _, _, _ = on_files.runner.submit_policy_plan("ours", start, goal).result()
        path_onnx, _, _, _ = service.runner.submit_policy_plan("ours", start, goal).result()
        np.testing.assert_array_equal(path_file.positions, path_onnx.positions)


def test_concurrent_clients_get_their_own_answers(zenoh_server) -> None:
    """Policy plans from 4 clients at once while an expert plan is in flight; each reply matches its request."""
    goals = [(90.0, 90.0), (100.0, 30.0), (30.0, 100.0), (60.0, 110.0)]
    results: dict[int, object] = {}

    def ask(i: int) -> None:
        with NoeClient(zenoh_server.endpoint, prefix="noetest") as c:
            planner = "expert" if i == 4 else "ours"
            goal = (70.0, 40.0) if i == 4 else goals[i]
            results[i] = c.plan(PlanRequest(planner, StartPose(20.0, 20.0), GoalPoint(*goal), timeout_s=2.0))

    threads = [threading.Thread(target=ask, args=(i,)) for i in (4, 0, 1, 2, 3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert sorted(results) == [0, 1, 2, 3, 4]
    for i, goal in enumerate(goals):
        heading = np.arctan2(goal[1] - 20.0, goal[0] - 20.0)
        _, _, yaw = euler_from_quaternion(np.asarray(results[i].quaternions_wxyz[0]))
        assert yaw == pytest.approx(heading, abs=1e-5)  # the vehicle set off toward this request's goal
    assert len({r.request_id for r in results.values()}) == 5


def _collect(client: NoeClient) -> tuple[dict[str, list[VehiclePose]], dict[str, list[VehiclePlan]]]:
    poses: dict[str, list[VehiclePose]] = {}
    plans: dict[str, list[VehiclePlan]] = {}
    client.subscribe_poses("*", lambda p: poses.setdefault(p.vehicle_id, []).append(p))
    client.subscribe_plans("*", lambda p: plans.setdefault(p.vehicle_id, []).append(p))
    return poses, plans


def _wait_done(poses: dict[str, list[VehiclePose]], vehicle: str, timeout_s: float = 60.0) -> list[VehiclePose]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = poses.get(vehicle, [])
        if got and got[-1].done:
            return got
        time.sleep(0.05)
    raise AssertionError(f"flight {vehicle} did not finish: {len(poses.get(vehicle, []))} poses")


def test_expert_flight_reaches_the_goal_with_ordered_poses(client: NoeClient, small_terrain: ElevationMap) -> None:
    poses, plans = _collect(client)
    goal = (70.0, 40.0)
    vehicle = client.fly(FlightRequest("expert", StartPose(20.0, 20.0), GoalPoint(*goal), rate_hz=20.0,
                                       time_scale=50.0, timeout_s=1.0))
    got = _wait_done(poses, vehicle)
    assert [p.seq for p in got] == list(range(len(got)))
    assert got[-1].reason == "reached goal"
    assert np.hypot(got[-1].position[0] - goal[0], got[-1].position[1] - goal[1]) < 2.5
    assert np.diff([p.t for p in got[:-1]]).min() > 0  # the done pose repeats the arrival
    assert got[-1].position == got[-2].position and got[-1].t == got[-2].t
    steps = np.linalg.norm(np.diff([p.position for p in got], axis=0), axis=1)
    assert steps.max() <= 5.0 / 20.0 + 1e-6  # cruise speed / rate
    xyz = np.asarray([p.position for p in got])
    assert (xyz[:, 2] > small_terrain.elevation(xyz[:, 0], xyz[:, 1])).all()
    assert len(plans[vehicle]) == 1 and plans[vehicle][0].plan.planner == "expert"


def test_policy_flights_replan_and_end(client: NoeClient) -> None:
    """Two vehicles at once over 60 m of nearly flat ground, re-planning every ``execute_m`` (30 m, the
    rollout's): each makes several plans, each plan starts where its vehicle was when it was made, and
    both reach the goal."""
    poses, plans = _collect(client)
    request = FlightRequest("ours", StartPose(10.0, 110.0), GoalPoint(70.0, 110.0), time_scale=100.0)
    vehicles = [client.fly(request), client.fly(request)]
    assert vehicles[0] != vehicles[1]
    for vehicle in vehicles:
        got = _wait_done(poses, vehicle)
        assert [p.seq for p in got] == list(range(len(got)))
        assert got[-1].reason == "reached goal", got[-1].reason
        made = plans[vehicle]
        assert [p.seq for p in made] == list(range(len(made)))
        assert len(made) >= 2, f"{len(made)} plans for 60 m at one plan per {RolloutConfig().execute_m:g} m"
        by_time = {p.t: p.position for p in got}
        for plan in made:  # simulated time stops while a plan is made: the pose at that time is its start
            assert plan.plan.waypoints[0] == pytest.approx(by_time[plan.t], abs=1e-6)
        assert np.hypot(*np.subtract(got[-1].position[:2], (70.0, 110.0))) < 1.0


def test_bad_flight_request_is_an_error(client: NoeClient) -> None:
    with pytest.raises(ServerError, match="outside the map"):
        client.fly(FlightRequest("ours", StartPose(-5.0, 20.0), GoalPoint(90.0, 90.0)))
    with pytest.raises(ServerError, match="rate_hz"):
        client.fly(FlightRequest("ours", StartPose(5.0, 20.0), GoalPoint(90.0, 90.0), rate_hz=0.0))



def test_zenohs_own_message_size_limit_drops_a_huge_query_before_it_is_assembled(zenoh_server, service) -> None:
    """A query far over the request limit never reaches the server's handler (nor its memory): zenoh's
    own limit drops it, and the server answers the next query. zenoh 1.10 enforces the limit on a
    link's first oversized message only (measured: later ones get through, to the codec's 413), so
    this sends the first on a fresh session."""
    from server.zenoh_transport import MAX_MESSAGE_BYTES

    raw = zenoh_server.settings.__class__(mode="client", listen=(), connect=(zenoh_server.endpoint,)).open()
    decoded = service.metrics.snapshot().get("invalid", {}).get("requests", 0)
    try:
        replies = list(raw.get("noetest/plan", payload=b" " * (2 * MAX_MESSAGE_BYTES), timeout=3.0))
        assert all(reply.ok is None for reply in replies)
        assert service.metrics.snapshot().get("invalid", {}).get("requests", 0) == decoded  # it never got there
        (reply,) = raw.get("noetest/health", timeout=10.0)
        assert reply.ok is not None
    finally:
        raw.close()


def test_health_says_whether_the_router_is_there(small_terrain: ElevationMap, listening) -> None:
    """A server that connects to a router reports it in health; cut off, it says so; when the router
    comes back on its endpoint, the server reconnects and plans are served through it again."""
    from server.service import PlanningService
    from server.session import ZenohSettings
    from server.zenoh_transport import ZenohServer

    router, endpoint = listening(lambda e: ZenohSettings(mode="router", listen=(e,)).open())
    request = PlanRequest("expert", StartPose(20.0, 20.0), GoalPoint(70.0, 40.0), timeout_s=0.5)
    with PlanningService(small_terrain) as svc:
        assert svc.health().router_connected is None  # no transport yet
        server, _ = listening(
            lambda e: ZenohServer(svc, ZenohSettings(listen=(e,), connect=(endpoint,), prefix="noeroute")))
        try:
            wait_for(lambda: svc.health().router_connected is True, 30.0, "the router link", interval_s=0.1)
            with NoeClient(endpoint, prefix="noeroute") as through_router:
                assert through_router.plan(request).feasible
            router.close()
            wait_for(lambda: svc.health().router_connected is False, 30.0, "the link to drop", interval_s=0.1)
            router = ZenohSettings(mode="router", listen=(endpoint,)).open()
            wait_for(lambda: svc.health().router_connected is True, 60.0, "the server to reconnect", interval_s=0.1)
            with NoeClient(endpoint, prefix="noeroute") as through_router:
                wait_for(lambda: _answers(through_router), 30.0, "the queryables", interval_s=0.5)
                assert through_router.plan(request).feasible
        finally:
            server.close()
            router.close()


def _answers(client: NoeClient) -> bool:
    try:
        client.health(timeout_s=2.0)
    except ServerError:
        return False
    return True
