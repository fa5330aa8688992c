"""Guarded flights and rollouts over zenoh: a real served (untrained) policy on the small hills.

An untrained policy flies its straight, level prior toward the goal; from (20, 20) to (90, 90) at
the start's mid-band altitude that line runs into the 25 m hill at (36, 48). Raw, the plan goes
under the terrain and is never committed; guarded, it goes over it.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from models.expert.verification import verify_path
from server.client import NoeClient, ServerError
from server.messages import (
    FlightRequest,
    GoalPoint,
    PlanRequest,
    StartPose,
    VehiclePlan,
    VehiclePose,
    WindSpec,
)
from terrains import ElevationLayers, ElevationMap

START, GOAL = (20.0, 20.0), (90.0, 90.0)


def _fly(client: NoeClient, guard: str, timeout_s: float = 90.0, **request: object
         ) -> tuple[list[VehiclePose], list[VehiclePlan]]:
    poses: dict[str, list[VehiclePose]] = {}
    plans: dict[str, list[VehiclePlan]] = {}
    client.subscribe_poses("*", lambda p: poses.setdefault(p.vehicle_id, []).append(p))
    client.subscribe_plans("*", lambda p: plans.setdefault(p.vehicle_id, []).append(p))
    vehicle = client.fly(FlightRequest("ours", StartPose(*START), GoalPoint(*GOAL), time_scale=100.0, guard=guard,
                                       **request))  # type: ignore[arg-type]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = poses.get(vehicle, [])
        if got and got[-1].done:
            return got, plans.get(vehicle, [])
        time.sleep(0.05)
    raise AssertionError(f"flight {vehicle} did not finish")


def _above_terrain(poses: list[VehiclePose], emap: ElevationMap) -> np.ndarray:
    xyz = np.asarray([p.position for p in poses])
    return xyz[:, 2] - np.asarray(emap.elevation(xyz[:, 0], xyz[:, 1]))


def test_raw_plan_into_a_hill_in_a_tailwind_is_not_committed_and_the_vehicle_loiters(
        client: NoeClient, small_terrain: ElevationMap) -> None:
    """The gatekeeper: the raw plan runs into the hill, so it is never committed; the vehicle flies
    its verified backup (a loiter at the start, grown for the wind) and the flight ends on it."""
    tailwind = WindSpec(1.0, 1.0, 0.2, seed=3)  # towards the goal, 28 % of the airspeed, with gusts
    poses, plans = _fly(client, "none", wind=tailwind, pose_noise_m=0.1)
    reason = poses[-1].reason
    assert reason.startswith("loitering: the plan goes under the terrain"), reason
    assert _above_terrain(poses, small_terrain).min() > 2.5  # never near the terrain
    assert not plans  # nothing was committed, so nothing was announced
    assert poses[-2].interventions >= 1 and all(p.backup is not None for p in poses)  # the last: the one it ends on
    backup = poses[0].backup
    assert backup is not None and backup.radius_m > 3.0 * (1 + 1.4 / 5.0) ** 2  # the turn radius grown for the wind
    track = np.asarray([p.position for p in poses])
    assert np.hypot(*(track[:, :2] - (backup.x, backup.y)).T).max() < backup.radius_m + 2.0  # on the backup
    assert max(p.cross_track_m for p in poses) < 2.5


def test_guarded_flight_over_the_hill_reaches_the_goal(client: NoeClient, small_terrain: ElevationMap) -> None:
    poses, plans = _fly(client, "map")
    assert poses[-1].reason == "reached goal"
    assert np.hypot(poses[-1].position[0] - GOAL[0], poses[-1].position[1] - GOAL[1]) < 1.0
    assert _above_terrain(poses, small_terrain).min() > 3.5  # the band's 5 m floor, less the tracking error
    assert all(p.backup is not None for p in poses[:-1]) and poses[-1].backup is None
    assert [p.seq for p in poses] == list(range(len(poses)))
    assert len(plans) >= 2 and all(p.plan.feasible and p.plan.guard == "map" for p in plans)
    track = np.asarray([p.position for p in poses])
    assert verify_path(track, small_terrain).min_clearance_m > 0


def test_goal_outside_the_band_gives_up_cleanly(client: NoeClient, small_terrain: ElevationMap) -> None:
    upper = float(ElevationLayers.build(small_terrain, 5.0, 15.0).upper.elevation(*GOAL))
    reply = client.plan(PlanRequest("ours", StartPose(*START), GoalPoint(*GOAL, z=upper + 20.0)))
    assert not reply.feasible and not reply.reached_goal
    assert "outside the elevation layers" in reply.reason
    assert len(reply.waypoints) <= 1


def test_goal_inside_the_terrain_is_an_error(client: NoeClient, small_terrain: ElevationMap) -> None:
    ground = float(small_terrain.elevation(36.0, 48.0))
    with pytest.raises(ServerError, match="goal.z = .* is under the terrain"):
        client.plan(PlanRequest("ours", StartPose(*START), GoalPoint(36.0, 48.0, z=ground - 3.0)))


def test_a_rollout_with_no_time_for_its_first_plan_is_a_timeout(client: NoeClient) -> None:
    with pytest.raises(ServerError, match="ours plan timed out after 0.0001 s"):
        client.plan(PlanRequest("ours", StartPose(10.0, 10.0), GoalPoint(110.0, 110.0), timeout_s=1e-4))
