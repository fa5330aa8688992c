"""The map guard's backup loiter, on the real case that needed it.

The shipped fixed-wing BC, map-guarded, on the generated country of seed 7 (no policy trains on it),
from pair 9 of ``tests/bench/bench_scaled_rollouts.py``: a plan leaves the vehicle 57 m over the
ground before a 133 m rise it cannot climb straight on at 0.15 rad. Before the backup, the rollout
stopped there, unsafe; now it circles up on its verified loiter and flies on to the goal, and every
stretch it flies ends where a verified backup starts.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from models.evaluation.reproduce import COUNTRY
from models.flight import Rollout
from models.flight.fixed_wing import Wind
from models.flight.gatekeeper import backup_at, loiter_radius_m
from models.policy.inference import PolicyPlanner
from models.policy.onnx_cache import SHIPPED_CHECKPOINTS
from models.vehicle import load_vehicle, scaled_terrain, training_world, world_scale
from terrains import ElevationLayers, generate_terrain
from terrains.rendering import TerrainRenderer

START_XY = (3768.41427672439, 23981.391986641742)
GOAL_XY = (4451.5633988242, 21103.896191913)
"""Pair 9 of the bench's 20 seeded pairs, in true metres."""


@pytest.fixture(scope="module")
def frame_rollout() -> tuple[Rollout, float]:
    policy = PolicyPlanner.load(SHIPPED_CHECKPOINTS / "fixed-wing" / "bc.onnx", threads=1)
    k = world_scale(training_world(policy.config), load_vehicle("fixed-wing"))
    assert isinstance(k, float)
    world = policy.config.expert
    emap = scaled_terrain(generate_terrain(seed=7, **COUNTRY), k)
    layers = ElevationLayers.build(emap, world.min_clearance_m, world.max_clearance_m, world.clearance_mode)
    with TerrainRenderer(emap, policy.config.camera) as renderer:
        yield Rollout(lambda p, g: (*policy.plan_to_goal(renderer, p, g), 0.0), emap, world, guard="map",
                      layers=layers, fov_deg=policy.config.camera.fov_deg, name="bc"), k


def test_a_ridge_too_steep_to_climb_straight_on_is_climbed_on_the_backup_loiter(frame_rollout) -> None:
    rollout, k = frame_rollout
    start, goal = (np.append(np.asarray(xy) / k, 0.0) for xy in (START_XY, GOAL_XY))
    start[2], goal[2] = (float(rollout.layers.middle(p[0], p[1])) for p in (start, goal))
    result = rollout.run(start, goal)
    assert result.reached_goal and result.path.feasible, result.path.reason
    assert all(step.safe for step in result.steps)
    backups = [step for step in result.steps if step.backup]
    assert backups, "this pair needs the backup: without it the rollout stops unsafe"
    radius = loiter_radius_m(rollout.expert, Wind())
    for step in backups:
        p = step.positions
        assert step.mode is None and len(step.raw) == 1 and step.check.within_limits
        assert np.all(np.diff(p[:, 2]) >= -1e-9), "a backup only climbs or holds its altitude"
        # a quarter of a circle of the loiter radius: the chord of a quarter turn is r sqrt(2)
        chord = float(np.hypot(*(p[-1, :2] - p[0, :2])))
        assert chord == pytest.approx(radius * math.sqrt(2.0), rel=0.02)
    assert result.check is not None and result.check.safe
    for step in result.steps[:-1]:  # the gatekeeper's invariant: every stretch flown ends where a backup starts
        assert backup_at(step.positions[-1], step.end_yaw, rollout.emap, rollout.layers, rollout.expert) is not None
