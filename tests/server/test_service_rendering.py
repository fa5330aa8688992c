"""The service's renderers: the pool's plans are the single renderer's, pixel for pixel; a renderer
lost mid-plan costs the plan nothing (its render goes to another), one lost twice is a clear 503
for that request only; a renderer lost while idle is replaced at once by the spare; closing leaves
no renderer process."""

from __future__ import annotations

import json
import os
import signal
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from waiting import in_background, wait_for

from server.images import decode_images
from server.messages import GoalPoint, PlanRequest, StartPose
from server.service import PlanningService, RequestError
from server.session import ServiceOptions
from terrains import ElevationMap
from terrains.render_pool import RenderPool


def _pool(service: PlanningService) -> RenderPool:
    (renderer,) = service.runner.renderers.values()  # both lite policies share one camera, so one pool
    assert isinstance(renderer, RenderPool)
    return renderer


def test_pool_plans_equal_the_single_renderers(service: PlanningService, small_terrain: ElevationMap,
                                               checkpoints: dict[str, Path]) -> None:
    requests = [PlanRequest(planner, StartPose(20.0, 20.0 + 7 * i), GoalPoint(90.0, 95.0 - 5 * i), include_images=True)
                for i, planner in enumerate(["ours", "bc", "ours", "bc"])]
    assert service.runner.render_workers >= 1 and len(_pool(service).pids) == service.runner.render_workers
    pooled = [service.plan(r) for r in requests]
    with PlanningService(small_terrain, policies=checkpoints, options=ServiceOptions(render_workers=0)) as serial:
        single = [serial.plan(r) for r in requests]
    for a, b in zip(pooled, single, strict=True):
        assert a.waypoints == b.waypoints and a.mode_costs == b.mode_costs
        for name, image in decode_images(a.images).items():
            assert np.array_equal(image, decode_images(b.images)[name]), name


def test_a_renderer_lost_mid_plan_costs_the_plan_nothing(small_terrain: ElevationMap,
                                                         checkpoints: dict[str, Path]) -> None:
    """The renderer under a plan's render is killed: the render goes to the other renderer, the plan
    is the one an undisturbed server makes, and the pool is whole again."""
    request = PlanRequest("ours", StartPose(20.0, 20.0), GoalPoint(90.0, 90.0))
    with PlanningService(small_terrain, policies={"ours": checkpoints["ours"]},
                         options=ServiceOptions(render_workers=2)) as svc:
        pool = _pool(svc)
        first = pool.pids[0]  # the first idle one: it gets the first render
        os.kill(first, signal.SIGSTOP)
        thread, out = in_background(svc.plan, request)
        wait_for(lambda: pool.busy == 1, 60.0, "the render to reach the renderer", interval_s=0.02)
        os.kill(first, signal.SIGKILL)
        thread.join(60)
        assert "value" in out, out
        assert out["value"].waypoints == svc.plan(request).waypoints
        wait_for(lambda: len(pool.pids) == 2 and first not in pool.pids, 60.0, "a new renderer", interval_s=0.05)
        assert pool.restarts == 1


def test_a_render_lost_twice_is_a_clear_error_for_that_request(small_terrain: ElevationMap,
                                                               checkpoints: dict[str, Path]) -> None:
    # a budget that outlasts the test's waits on a loaded machine: the 503 must not become a 504
    request = PlanRequest("ours", StartPose(20.0, 20.0), GoalPoint(90.0, 90.0), timeout_s=120.0)
    with PlanningService(small_terrain, policies={"ours": checkpoints["ours"]},
                         options=ServiceOptions(render_workers=2)) as svc:
        pool = _pool(svc)
        first, second = pool.pids  # idle in this order
        for pid in (first, second):
            os.kill(pid, signal.SIGSTOP)
        thread, out = in_background(svc.plan, request)
        wait_for(lambda: pool.busy == 1, 60.0, "the render to reach the first renderer", interval_s=0.02)
        os.kill(first, signal.SIGKILL)
        wait_for(lambda: first not in pool.pids and pool.busy == 1, 60.0, "the render to reach the second",
                 interval_s=0.02)
        os.kill(second, signal.SIGKILL)
        thread.join(60)
        error = out.get("error")
        assert isinstance(error, RequestError) and error.status == 503
        assert f"ours: renderer process {second} died while rendering (killed by SIGKILL)" in str(error)
        assert svc.plan(request).feasible  # the replacements answer the next one
        pids = pool.pids + pool.spare_pids
    assert not any(_running(p) for p in pids)


def test_an_idle_renderer_killed_is_replaced_before_any_plan_finds_it(small_terrain: ElevationMap,
                                                                      checkpoints: dict[str, Path]) -> None:
    with PlanningService(small_terrain, policies={"ours": checkpoints["ours"]},
                         options=ServiceOptions(render_workers=1)) as svc:
        pool = _pool(svc)
        (pid,) = pool.pids
        wait_for(lambda: len(pool.spare_pids) == 1, 60.0, "the spare renderer", interval_s=0.05)
        (spare,) = pool.spare_pids
        os.kill(pid, signal.SIGKILL)
        wait_for(lambda: pool.pids == [spare], 60.0, "the spare to take over", interval_s=0.05)
        assert pool.restarts == 1 and not _running(pid)
        wait_for(lambda: len(pool.spare_pids) == 1 and pool.spare_pids != [spare], 60.0, "a new spare",
                 interval_s=0.05)


def test_a_full_policy_line_is_busy_with_a_retry_after(small_terrain: ElevationMap, checkpoints: dict[str, Path],
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """One policy thread, no room in line: a plan while it is busy is refused at once, over HTTP a
    503 with ``Retry-After``."""
    import server.policy_runner as policy_runner
    from server.http_transport import HttpServer

    monkeypatch.setattr(policy_runner, "POLICY_WAITING", 0)
    request = PlanRequest("ours", StartPose(20.0, 20.0), GoalPoint(90.0, 90.0), timeout_s=1.0)
    with PlanningService(small_terrain, policies={"ours": checkpoints["ours"]},
                         options=ServiceOptions(render_workers=1, policy_workers=1)) as svc:
        pool = _pool(svc)
        (pid,) = pool.pids
        os.kill(pid, signal.SIGSTOP)
        thread, _ = in_background(svc.plan, request)
        wait_for(lambda: pool.busy == 1, 60.0, "the first plan to render", interval_s=0.02)
        http = HttpServer(svc, "127.0.0.1", 0)
        try:
            with pytest.raises(urllib.error.HTTPError) as refused:
                urllib.request.urlopen(urllib.request.Request(f"{http.url}/plan", data=request.to_json()), timeout=30)
        finally:
            http.close()
            os.kill(pid, signal.SIGCONT)
        thread.join(60)
    assert refused.value.code == 503 and refused.value.headers["Retry-After"] == "1"
    assert "busy: 1 policy plans in hand already" in json.loads(refused.value.read())["error"]



def test_requests_built_in_python_are_bounded_too(service: PlanningService) -> None:
    for request, expected in [
        (PlanRequest("ours", StartPose(1e308, 20.0), GoalPoint(90.0, 90.0)), "start.x must be in"),
        (PlanRequest("ours", StartPose(20.0, 20.0, z=1e30), GoalPoint(90.0, 90.0)), "start.z must be in"),
        (PlanRequest("ours", StartPose(20.0, 20.0), GoalPoint(90.0, 90.0), timeout_s=1e9), "timeout_s must be in"),
    ]:
        with pytest.raises(RequestError, match=expected):
            service.plan(request)


def _running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False
