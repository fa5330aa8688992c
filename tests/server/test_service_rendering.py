"""The service's renderers: the pool's plans are the single renderer's, pixel for pixel; a renderer
lost mid-plan is a clear 503 for that request only; closing leaves no renderer process."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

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


def test_a_renderer_lost_mid_plan_is_a_clear_error_for_that_request(small_terrain: ElevationMap,
                                                                    checkpoints: dict[str, Path]) -> None:
    request = PlanRequest("ours", StartPose(20.0, 20.0), GoalPoint(90.0, 90.0))
    with PlanningService(small_terrain, policies={"ours": checkpoints["ours"]},
                         options=ServiceOptions(render_workers=1)) as svc:
        pool = _pool(svc)
        (pid,) = pool.pids
        os.kill(pid, signal.SIGSTOP)
        errors: list[Exception] = []

        def plan() -> None:
            try:
                svc.plan(request)
            except RequestError as exc:
                errors.append(exc)

        thread = threading.Thread(target=plan)
        thread.start()
        time.sleep(0.5)
        os.kill(pid, signal.SIGKILL)
        thread.join(30)
        assert len(errors) == 1 and errors[0].status == 503
        assert f"ours: renderer process {pid} died while rendering (killed by SIGKILL)" in str(errors[0])
        assert svc.plan(request).feasible  # the replacement answers the next one
        pids = pool.pids
    assert not any(_running(p) for p in pids)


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
