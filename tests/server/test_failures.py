"""What the server does when things go wrong, with the real components: expert workers killed
under a job, while idle and past a deadline, shutdown with requests and flights in flight, too
many flights, plans that time out or cannot be made, internal errors on both transports."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from waiting import in_background, wait_for

from server.client import NoeClient, ServerError
from server.clients import EXPERT_PER_CLIENT, FLIGHTS_PER_CLIENT
from server.flight import MAX_FLIGHTS, FlightManager
from server.http_transport import HttpServer
from server.messages import (
    ErrorReply,
    FlightRequest,
    GoalPoint,
    Message,
    PlanReply,
    PlanRequest,
    StartPose,
    VehiclePose,
)
from server.service import SHUTTING_DOWN, PlanningService, RequestError
from server.session import ZenohSettings
from server.zenoh_transport import ZenohServer
from terrains import ElevationMap


def expert_workers() -> set[int]:
    """Pids of this process's spawned worker processes (the expert pool's, its spare included)."""
    pids = set()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == os.getpid() and b"spawn_main" in cmdline and stat.rsplit(")", 1)[1].split()[0] != "Z":
            pids.add(int(entry.name))
    return pids




def post_plan(url: str, request: PlanRequest) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(urllib.request.Request(f"{url}/plan", data=request.to_json()),
                                    timeout=120) as response:
            return response.status, response.read()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read()



LONG_EXPERT = PlanRequest("expert", StartPose(20.0, 20.0), GoalPoint(100.0, 90.0), timeout_s=60.0)
"""An expert request that keeps its worker busy for a minute."""


@pytest.fixture()
def expert_service(small_terrain: ElevationMap):
    """A service with the expert only, of its own: these tests end its workers."""
    with PlanningService(small_terrain) as svc:
        wait_for(lambda: whole(svc), 60.0, "the expert worker and its spare to be ready", interval_s=0.05)
        yield svc


def whole(svc: PlanningService) -> bool:
    """Whether the expert pool has its one worker and its one spare ready, and no other process."""
    pool = svc.expert
    return len(pool.pids) == len(pool.spare_pids) == 1 and set(pool.pids + pool.spare_pids) == expert_workers()


def short_expert(timeout_s: float = 1.0) -> PlanRequest:
    """An expert request answered in about its ``timeout_s``."""
    return PlanRequest("expert", StartPose(20.0, 20.0), GoalPoint(70.0, 40.0), timeout_s=timeout_s)


def test_a_worker_killed_under_a_job_costs_the_request_nothing(expert_service) -> None:
    """SIGKILL (as the OOM killer sends it) of the worker running a request: the job is retried on
    the spare, which takes the dead one's place at once, and answered; the pool is whole again."""
    http = HttpServer(expert_service, "127.0.0.1", 0)
    try:
        (worker,), (spare,) = expert_service.expert.pids, expert_service.expert.spare_pids
        os.kill(worker, signal.SIGSTOP)  # frozen: the job is surely in its hands when it dies
        thread, out = in_background(post_plan, http.url, short_expert(3.0))
        wait_for(lambda: expert_service.expert.busy == 1, 60.0, "the job to reach the worker", interval_s=0.05)
        os.kill(worker, signal.SIGKILL)
        thread.join(60)
        status, body = out["value"]
        assert status == 200 and PlanReply.from_json(body).feasible
        assert expert_service.expert.restarts == 1 and worker not in expert_workers()
        assert expert_service.expert.pids == [spare]
        wait_for(lambda: whole(expert_service), 60.0, "a new spare", interval_s=0.05)
    finally:
        http.close()


def test_a_request_whose_retry_dies_too_is_a_500_and_the_pool_is_whole_again(expert_service) -> None:
    (worker,) = expert_service.expert.pids
    os.kill(worker, signal.SIGSTOP)
    thread, out = in_background(expert_service.plan, short_expert(5.0))
    wait_for(lambda: expert_service.expert.busy == 1, 60.0, "the job to reach the worker", interval_s=0.05)
    os.kill(worker, signal.SIGKILL)
    wait_for(lambda: expert_service.expert.busy == 1 and worker not in expert_service.expert.pids, 60.0,
             "the retry to reach the replacement", interval_s=0.02)
    (second,) = expert_service.expert.pids
    os.kill(second, signal.SIGKILL)
    thread.join(60)
    error = out["error"]
    assert isinstance(error, RequestError) and error.status == 500
    assert "the expert worker died under this request and under its retry; both have been replaced" in str(error)
    wait_for(lambda: len(expert_service.expert.pids) == 1, 60.0, "a third worker", interval_s=0.05)
    assert expert_service.plan(short_expert()).feasible


def test_an_idle_worker_killed_is_replaced_before_any_request_finds_it(expert_service) -> None:
    """The worker dies between requests: its spare takes its place on its own, a new spare starts,
    and no request fails."""
    (worker,), (spare,) = expert_service.expert.pids, expert_service.expert.spare_pids
    os.kill(worker, signal.SIGKILL)
    wait_for(lambda: expert_service.expert.pids == [spare], 60.0, "the spare to take over", interval_s=0.05)
    assert worker not in expert_workers()
    wait_for(lambda: whole(expert_service), 60.0, "a new spare", interval_s=0.05)
    assert all(expert_service.plan(short_expert()).feasible for _ in range(2))


def test_a_job_past_its_deadline_ends_its_worker(expert_service, monkeypatch: pytest.MonkeyPatch) -> None:
    """A job still running at its request's deadline cannot be cancelled: its worker is killed then,
    and replaced, so that it holds nobody else up."""
    import server.expert_pool as expert_pool

    (worker,) = expert_service.expert.pids
    os.kill(worker, signal.SIGSTOP)  # a job that never ends
    monkeypatch.setattr(expert_pool, "EXPERT_GRACE_S", 1.0)
    t0 = time.monotonic()
    with pytest.raises(RequestError, match="expert timed out after 2 s") as timed_out:
        expert_service.plan(short_expert())
    assert timed_out.value.status == 504 and time.monotonic() - t0 < 10.0
    assert worker not in expert_workers(), "the worker outlived its job's deadline"
    monkeypatch.undo()
    wait_for(lambda: len(expert_service.expert.pids) == 1, 60.0, "a new worker", interval_s=0.05)
    assert expert_service.plan(short_expert()).feasible


def test_a_short_request_behind_a_long_job_gets_a_worker_of_its_own(expert_service,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """A long job holds the one worker: a short request is planned at once on one more worker (the
    spare), which is retired when the long job ends; long jobs never take it."""
    import server.expert_pool as expert_pool

    monkeypatch.setattr(expert_pool, "LONG_JOB_S", 3.0)
    pool = expert_service.expert
    (worker,), (spare,) = pool.pids, pool.spare_pids
    long_job, long_out = in_background(expert_service.plan, short_expert(4.0))
    wait_for(lambda: pool.busy == 1, 30.0, "the long job to start", interval_s=0.02)
    second_long, second_out = in_background(expert_service.plan, short_expert(3.5))
    assert expert_service.plan(short_expert(0.5)).feasible
    assert long_job.is_alive() and sorted(pool.pids) == sorted([worker, spare])
    long_job.join(60)
    second_long.join(60)
    assert long_out["value"].feasible and second_out["value"].feasible  # the second long one waited its turn
    wait_for(lambda: len(pool.pids) == 1 and whole(expert_service), 60.0, "the extra worker retired, a new spare",
             interval_s=0.05)


def test_shutdown_answers_requests_in_flight_with_503_and_ends_the_expert_workers(
        expert_service, listening) -> None:
    """An expert plan in flight on each transport when the server shuts down the way ``noe serve``
    does: both get the 503 at once instead of waiting out their minute, and no worker survives."""
    from server.cli import shut_down

    zenoh_server, endpoint = listening(lambda e: ZenohServer(expert_service, ZenohSettings(listen=(e,), prefix="noedown")))
    http = HttpServer(expert_service, "127.0.0.1", 0)
    workers = expert_workers()
    client = NoeClient(endpoint, prefix="noedown")
    try:
        over_http, http_out = in_background(post_plan, http.url, LONG_EXPERT)
        over_zenoh, zenoh_out = in_background(client.plan, LONG_EXPERT)
        time.sleep(1.5)
        t0 = time.monotonic()
        shut_down(expert_service, zenoh_server, http)
        assert time.monotonic() - t0 < 15.0
        over_http.join(10)
        over_zenoh.join(10)
        status, body = http_out["value"]
        assert status == 503 and ErrorReply.from_json(body).error == SHUTTING_DOWN
        assert isinstance(zenoh_out.get("error"), ServerError) and SHUTTING_DOWN in str(zenoh_out["error"])
        assert not workers & expert_workers(), "an expert worker outlived the shutdown"
        with pytest.raises(RequestError, match="shutting down"):
            expert_service.plan(LONG_EXPERT)
    finally:
        client.close()


def test_one_client_may_hold_only_its_share_of_the_experts_line(expert_service, monkeypatch: pytest.MonkeyPatch) -> None:
    """EXPERT_PER_CLIENT requests in flight from one client: its next is a 429 at once, over HTTP
    too (a client there is its peer address), while another client's request still gets in line."""
    import server.expert_pool as expert_pool

    (worker,) = expert_service.expert.pids
    os.kill(worker, signal.SIGSTOP)  # every request below waits out its deadline
    monkeypatch.setattr(expert_pool, "EXPERT_GRACE_S", 2.0)
    local, other = "http:127.0.0.1", "http:10.0.0.2"
    held = [in_background(expert_service.plan, short_expert(0.5), None, None, local)
            for _ in range(EXPERT_PER_CLIENT)]
    wait_for(lambda: expert_service.expert_limit.held(local) == EXPERT_PER_CLIENT, 30.0, "the requests in flight",
             interval_s=0.02)
    with pytest.raises(RequestError, match=f"client {local} has {EXPERT_PER_CLIENT} expert requests in flight"
                       ) as refused:
        expert_service.plan(short_expert(0.5), client=local)
    assert refused.value.status == 429
    http = HttpServer(expert_service, "127.0.0.1", 0)
    try:
        status, body = post_plan(http.url, short_expert(0.5))
    finally:
        http.close()
    assert status == 429 and f"client {local} has" in ErrorReply.from_json(body).error
    thread, out = in_background(expert_service.plan, short_expert(0.5), None, None, other)
    thread.join(30)
    assert "value" in out or out["error"].status == 504  # in line, not refused
    for thread, out in held:
        thread.join(30)
        assert isinstance(out.get("error"), RequestError) and out["error"].status == 504
    assert expert_service.expert_limit.held(local) == expert_service.expert_limit.held(other) == 0


@pytest.fixture()
def narrow_zenoh(expert_service, listening, monkeypatch: pytest.MonkeyPatch):
    """A zenoh server on the expert-only service whose plan lane has 1 thread and room for 1 more
    query, and whose expert worker is frozen: every expert request holds its place to its deadline."""
    import server.expert_pool as expert_pool
    import server.zenoh_transport as zenoh_transport

    monkeypatch.setattr(zenoh_transport, "PLAN_WORKERS", 1)
    monkeypatch.setattr(zenoh_transport, "PLAN_WAITING", 1)
    monkeypatch.setattr(expert_pool, "EXPERT_GRACE_S", 3.0)
    server, endpoint = listening(lambda e: ZenohServer(expert_service, ZenohSettings(listen=(e,), prefix="noebusy")))
    (worker,) = expert_service.expert.pids
    os.kill(worker, signal.SIGSTOP)
    try:
        with NoeClient(endpoint, prefix="noebusy") as client:
            yield client
    finally:
        server.close()


def test_a_full_plan_lane_answers_busy_at_once_and_health_still_answers(narrow_zenoh, expert_service) -> None:
    zid = narrow_zenoh._session.info.zid()
    running, _ = in_background(narrow_zenoh.plan, short_expert(1.0))
    wait_for(lambda: expert_service.expert_limit.held(f"zenoh:{zid}") == 1, 30.0, "the first plan to run",
             interval_s=0.02)
    waiting, _ = in_background(narrow_zenoh.plan, short_expert(1.0))
    time.sleep(0.5)  # the second takes the lane's one place in line
    with pytest.raises(ServerError, match="busy: 2 plan queries in hand already; try again in 1 s"):
        narrow_zenoh.plan(short_expert(1.0))
    assert narrow_zenoh.health().planners == ["expert"]  # its own lane
    running.join(30)
    waiting.join(30)


def test_a_query_that_waited_longer_than_its_client_is_answered_busy_unworked(
        narrow_zenoh, expert_service, monkeypatch: pytest.MonkeyPatch) -> None:
    import server.zenoh_transport as zenoh_transport

    monkeypatch.setattr(zenoh_transport, "QUERY_MARGIN_S", 0.0)  # its client waits its budget, 0.5 s
    zid = narrow_zenoh._session.info.zid()
    running, _ = in_background(narrow_zenoh.plan, short_expert(1.0))  # holds the thread 4 s
    wait_for(lambda: expert_service.expert_limit.held(f"zenoh:{zid}") == 1, 30.0, "the first plan to run",
             interval_s=0.02)
    with pytest.raises(ServerError, match=r"busy: the query waited \d+\.\d s for a thread, longer than its client"):
        narrow_zenoh.plan(short_expert(0.5))
    running.join(30)
    assert expert_service.metrics.snapshot()["expert"]["requests"] == 1  # the first; the late one was not planned


class Recorder:
    """A flight manager's publisher that keeps every message, by vehicle."""

    def __init__(self) -> None:
        self.poses: dict[str, list[VehiclePose]] = {}
        self.lock = threading.Lock()

    def __call__(self, suffix: str, message: Message) -> None:
        if isinstance(message, VehiclePose):
            with self.lock:
                self.poses.setdefault(message.vehicle_id, []).append(message)

    def ends(self) -> dict[str, str]:
        with self.lock:
            return {v: got[-1].reason for v, got in self.poses.items() if got and got[-1].done}


def test_too_many_flights_are_refused_and_shutdown_ends_every_flight_mid_air(service) -> None:
    recorder = Recorder()
    manager = FlightManager(service, recorder)
    slow = FlightRequest("ours", StartPose(10.0, 110.0), GoalPoint(110.0, 110.0), time_scale=1.0)  # 20 s, flat
    try:
        vehicles = [manager.start(slow) for _ in range(MAX_FLIGHTS)]
        with pytest.raises(RequestError, match=f"{MAX_FLIGHTS} vehicles are flying already") as refused:
            manager.start(slow)
        assert refused.value.status == 503
        wait_for(lambda: all(len(recorder.poses.get(v, [])) > 2 for v in vehicles), 60.0, "every flight to move",
                 interval_s=0.05)
        assert not recorder.ends()
    finally:
        manager.close()
    ends = recorder.ends()
    assert set(ends) == set(vehicles) and set(ends.values()) == {"server shutting down"}
    for vehicle in vehicles:
        got = recorder.poses[vehicle]
        assert [p.seq for p in got] == list(range(len(got))) and [p.done for p in got].count(True) == 1


def test_one_client_may_fly_only_its_share_of_the_vehicles(service) -> None:
    manager = FlightManager(service, Recorder())
    slow = FlightRequest("ours", StartPose(10.0, 110.0), GoalPoint(110.0, 110.0), time_scale=1.0)
    try:
        for _ in range(FLIGHTS_PER_CLIENT):
            manager.start(slow, client="zenoh:a")
        with pytest.raises(RequestError, match=f"client zenoh:a has {FLIGHTS_PER_CLIENT} vehicles flying") as refused:
            manager.start(slow, client="zenoh:a")
        assert refused.value.status == 429
        manager.start(slow, client="zenoh:b")
    finally:
        manager.close()
    assert manager.per_client.held("zenoh:a") == manager.per_client.held("zenoh:b") == 0


@pytest.mark.parametrize(("request_", "reason"), [
    (FlightRequest("ours", StartPose(100.0, 10.0), GoalPoint(100.0, 70.0), timeout_s=1e-4),
     "stopped: the ours plan took longer than 0.0001 s"),
    (FlightRequest("expert", StartPose(20.0, 20.0, 60.0), GoalPoint(70.0, 40.0), timeout_s=1.0),
     "no plan: start z = 60.0 m is outside the elevation layers"),
    (FlightRequest("expert", StartPose(10.0, 10.0), GoalPoint(110.0, 110.0), timeout_s=1e-4),
     "no plan: no path between the layers found within 0.0001 s"),
])
def test_a_flight_whose_plan_fails_ends_saying_why(service, request_: FlightRequest, reason: str) -> None:
    recorder = Recorder()
    manager = FlightManager(service, recorder)
    try:
        vehicle = manager.start(request_)
        wait_for(lambda: vehicle in recorder.ends(), 60.0, "the flight to end", interval_s=0.05)
    finally:
        manager.close()
    assert recorder.ends()[vehicle].startswith(reason), recorder.ends()[vehicle]
    assert [p.done for p in recorder.poses[vehicle]] == [False, True]  # the start, then the end there


@pytest.fixture()
def http(service):
    server = HttpServer(service, "127.0.0.1", 0)
    yield server
    server.close()


def test_internal_errors_are_500_and_error_replies_on_both_transports(service, http, listening,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """A bug in answering one request (here: the service raising what it never should) is an error
    reply on each transport, and the server goes on serving."""
    def broken(request: PlanRequest, *args: object, **kwargs: object) -> PlanReply:
        raise ZeroDivisionError("a bug")

    request = PlanRequest("ours", StartPose(20.0, 20.0), GoalPoint(90.0, 90.0))
    monkeypatch.setattr(service, "plan", broken)
    zenoh_server, endpoint = listening(  # takes the bug
        lambda e: ZenohServer(service, ZenohSettings(listen=(e,), prefix="noebug")))
    try:
        status, body = post_plan(http.url, request)
        assert status == 500 and "internal error" in ErrorReply.from_json(body).error
        with NoeClient(endpoint, prefix="noebug") as client:
            with pytest.raises(ServerError, match="internal error"):
                client.plan(request)
            monkeypatch.undo()
            assert client.health().planners == ["expert", "bc", "ours"]  # still serving
        assert post_plan(http.url, request)[0] == 200
    finally:
        zenoh_server.close()


def test_a_policy_plan_past_its_timeout_is_a_504(http, client) -> None:
    request = PlanRequest("ours", StartPose(20.0, 20.0), GoalPoint(90.0, 90.0), timeout_s=1e-4)
    status, body = post_plan(http.url, request)
    assert status == 504 and "ours plan timed out after 0.0001 s" in json.loads(body)["error"]
    with pytest.raises(ServerError, match="ours plan timed out after 0.0001 s"):
        client.plan(request)


def test_a_router_restarted_under_four_clients_answers_no_request_wrongly(small_terrain: ElevationMap,
                                                                         checkpoints: dict[str, Path],
                                                                         listening) -> None:
    """4 clients plan through a real zenoh router, the only way they reach the server. The router
    goes: health says ``router_connected`` false; it comes back on its endpoint: every client plans
    again on its old session, and no reply, ever, answers another request than the one sent."""
    from msgspec.structs import replace

    from server.session import ServiceOptions

    router, endpoint = listening(lambda e: ZenohSettings(mode="router", listen=(e,)).open())
    options = ServiceOptions(render_workers=1, policy_workers=2)
    request = PlanRequest("ours", StartPose(20.0, 20.0), GoalPoint(90.0, 90.0), mode="single", guard="none")
    answered = [0] * 4
    wrong, failures, stop = [], [], threading.Event()

    def plan_in_a_loop(client: NoeClient, i: int) -> None:
        while not stop.is_set():
            sent = replace(request, request_id=f"c{i}-{answered[i]}-{time.monotonic_ns()}")
            try:
                reply = client.plan(sent)
            except ServerError as exc:
                failures.append(str(exc))
                stop.wait(0.1)
                continue
            if reply.request_id != sent.request_id or reply.planner != "ours":
                wrong.append((sent.request_id, reply.request_id))
            answered[i] += 1

    with PlanningService(small_terrain, policies={"ours": checkpoints["ours"]}, options=options) as svc:
        server = ZenohServer(svc, ZenohSettings(mode="client", connect=(endpoint,), prefix="noerestart"))
        clients = [NoeClient(endpoint, prefix="noerestart") for _ in range(4)]
        threads = [threading.Thread(target=plan_in_a_loop, args=(c, i), daemon=True) for i, c in enumerate(clients)]
        try:
            wait_for(lambda: svc.health().router_connected is True, 30.0, "the server's router link", interval_s=0.1)
            for thread in threads:
                thread.start()
            wait_for(lambda: min(answered) >= 2, 60.0, "every client to plan", interval_s=0.05)
            router.close()
            wait_for(lambda: svc.health().router_connected is False, 30.0, "health to say no router", interval_s=0.05)
            before = list(answered)
            router = ZenohSettings(mode="router", listen=(endpoint,)).open()
            wait_for(lambda: all(a > b for a, b in zip(answered, before, strict=True)), 60.0,
                     "every client to plan again", interval_s=0.1)
            assert svc.health().router_connected is True
        finally:
            stop.set()
            for thread in threads:
                thread.join(30)
            for client in clients:
                client.close()
            server.close()
            router.close()
    assert not wrong, f"replies to other requests: {wrong[:3]}"
    assert not [f for f in failures if "internal error" in f], failures[:3]
