"""What one flight may cost: poses and wall-clock time bounded before it starts, and a stop that
ends even the slowest replay at once (real expert flights, no transport)."""

from __future__ import annotations

import json
import re
import threading
import time

import numpy as np
import pytest

from server.codec import MessageError
from server.flight import MAX_FLIGHT_POSES, MAX_FLIGHT_S, FlightManager
from server.messages import FlightRequest, GoalPoint, Message, StartPose, VehiclePose, WindSpec
from server.service import PlanningService, RequestError
from server.session import ServiceOptions
from terrains import ElevationMap


class Poses:
    """What a :class:`FlightManager` publishes, kept per vehicle."""

    def __init__(self) -> None:
        self.poses: list[VehiclePose] = []
        self.arrived = threading.Condition()

    def publish(self, _suffix: str, message: Message) -> None:
        if isinstance(message, VehiclePose):
            with self.arrived:
                self.poses.append(message)
                self.arrived.notify_all()

    def wait_for(self, done: bool, timeout_s: float) -> VehiclePose:
        with self.arrived:
            assert self.arrived.wait_for(lambda: any(p.done or (not done and p.seq >= 1) for p in self.poses),
                                         timeout_s), f"no {'final' if done else 'second'} pose in {timeout_s} s"
            return self.poses[-1]


@pytest.fixture(scope="module")
def wide_service():
    """A gentle 2 km slope: long enough a flight to reach the caps."""
    y, x = np.mgrid[0:201, 0:201]
    emap = ElevationMap((0.02 * (x + y)).astype(np.float32), 10.0)
    with PlanningService(emap, policies={},
                         options=ServiceOptions(render_workers=0, policy_workers=1)) as service:
        yield service


@pytest.mark.parametrize(("speed", "rate", "time_scale", "expected"), [
    (0.5, 200.0, 100.0, f"poses (2546 m x 200 Hz / 0.5 m/s), over the limit of {MAX_FLIGHT_POSES:,}"),
    (None, 20.0, 0.1, f"5,091 s (2546 m / 5 m/s / time_scale 0.1), over the limit of {MAX_FLIGHT_S:g} s"),
])
def test_a_flight_over_the_caps_is_refused_before_it_starts(wide_service, speed, rate, time_scale, expected) -> None:
    flights = FlightManager(wide_service, Poses().publish)
    request = FlightRequest("expert", StartPose(100.0, 100.0), GoalPoint(1900.0, 1900.0), speed_mps=speed,
                            rate_hz=rate, time_scale=time_scale, timeout_s=0.5)
    with pytest.raises(RequestError, match=re.escape(expected)) as info:
        flights.start(request)
    assert info.value.status == 400 and "\n" not in str(info.value)
    assert wide_service.flights_active == 0


def test_a_flight_within_the_caps_flies(wide_service) -> None:
    poses = Poses()
    flights = FlightManager(wide_service, poses.publish)
    vehicle = flights.start(FlightRequest("expert", StartPose(100.0, 100.0), GoalPoint(1900.0, 1900.0),
                                          rate_hz=20.0, time_scale=1.0, timeout_s=0.5))  # 10,000 poses, 509 s
    assert poses.wait_for(done=False, timeout_s=60.0).vehicle_id == vehicle  # it took off (and may find no plan)
    flights.close()


@pytest.fixture(scope="module")
def expert_service(small_terrain):
    with PlanningService(small_terrain, policies={},
                         options=ServiceOptions(render_workers=0, policy_workers=1)) as service:
        yield service


def test_stop_ends_the_slowest_replay_at_once(expert_service) -> None:
    """At the slowest rate and time scale a flight waits 10 s between poses; a stop ends that wait."""
    poses = Poses()
    flights = FlightManager(expert_service, poses.publish)
    flights.start(FlightRequest("expert", StartPose(20.0, 20.0), GoalPoint(90.0, 90.0), rate_hz=1.0, time_scale=0.1,
                                timeout_s=1.0))
    poses.wait_for(done=False, timeout_s=60.0)  # flying: the first step's pose is out, the wait for the next begun
    t0 = time.monotonic()
    flights.stop()
    last = poses.wait_for(done=True, timeout_s=30.0)
    assert time.monotonic() - t0 < 2.0
    assert last.reason == "server shutting down" and [p.seq for p in poses.poses] == list(range(len(poses.poses)))
    flights.close()


@pytest.mark.parametrize(("wind", "message"), [
    (WindSpec(east_mps=3.5), "past 60% of the airspeed 5 m/s"),
    (WindSpec(north_mps=2.0, gust_mps=0.5), "with 0.5 m/s gusts is past 60%"),
])
def test_a_wind_the_vehicle_cannot_fly_in_is_refused_before_take_off(wide_service: PlanningService, wind: WindSpec,
                                                                     message: str) -> None:
    poses = Poses()
    flights = FlightManager(wide_service, poses.publish)
    with pytest.raises(RequestError, match=re.escape(message)) as refused:
        flights.start(FlightRequest("expert", StartPose(100.0, 100.0), GoalPoint(300.0, 300.0), wind=wind))
    assert refused.value.status == 400 and poses.poses == []


def test_wind_and_pose_noise_settings_are_bounded_by_the_schema() -> None:
    base = {"planner": "expert", "start": {"x": 1, "y": 2}, "goal": {"x": 50, "y": 60}}
    for extra, fragment in (({"wind": {"gust_mps": -1}}, "wind.gust_mps"), ({"pose_noise_m": -0.1}, "pose_noise_m"),
                            ({"wind": {"east_mps": float("nan")}}, "wind.east_mps"),
                            ({"wind": {"spin": 1}}, "spin")):
        with pytest.raises(MessageError, match=re.escape(fragment)):
            FlightRequest.from_json(json.dumps({**base, **extra}))
