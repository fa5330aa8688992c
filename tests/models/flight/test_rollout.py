"""The rollout with a real (untrained, tiny) policy and the real renderer on the small hills.

An untrained policy flies its straight, level prior toward the goal; from (20, 20) toward (90, 90)
at the start's mid-band altitude that line runs into the 25 m hill at (36, 48).
"""

from __future__ import annotations

import numpy as np
import pytest

from models.config import ExpertConfig
from models.evaluation.metrics import dynamic_infeasible_share
from models.expert.verification import verify_path
from models.flight import Rollout, RolloutConfig
from terrains import ElevationLayers, ElevationMap, NoeError

EXPERT = ExpertConfig()


@pytest.fixture(scope="module")
def policy(tmp_path_factory, small_terrain: ElevationMap):
    import torch

    from models.config import PolicyConfig, preset
    from models.policy.checkpoint import save_checkpoint
    from models.policy.inference import PolicyPlanner
    from models.policy.network import build_policy
    from terrains import terrain_id
    from terrains.camera import CameraConfig

    cfg = preset("lite", camera=CameraConfig(width=32, height=32),
                 policy=PolicyConfig(encoder="narrow_resnet", widths=(8, 8, 16, 16), blocks=(1, 1, 1, 1),
                                     mlp_hidden=32))
    path = tmp_path_factory.mktemp("rollout") / "ours.pt"
    torch.manual_seed(0)  # the same untrained network on every run
    save_checkpoint(path, {"config": cfg, "method": "ours", "terrain_id": terrain_id(small_terrain),
                           "dataset_id": "test", "model": build_policy(cfg).state_dict(), "optimizer": {},
                           "scheduler": {}, "epoch": 0, "history": []})
    return PolicyPlanner.load(path)


@pytest.fixture(scope="module")
def renderer(policy, small_terrain: ElevationMap):
    from terrains.rendering import TerrainRenderer

    with TerrainRenderer(small_terrain, policy.config.camera) as r:
        yield r


@pytest.fixture(scope="module")
def layers(small_terrain: ElevationMap) -> ElevationLayers:
    return ElevationLayers.build(small_terrain, EXPERT.min_clearance_m, EXPERT.max_clearance_m)


def make(policy, renderer, small_terrain, layers, guard: str, calibration=None, **config) -> Rollout:
    def plan_at(position, goal):
        return (*policy.plan_to_goal(renderer, position, goal), 0.0)

    return Rollout(plan_at, small_terrain, EXPERT, guard=guard, config=RolloutConfig(**config), layers=layers,
                   name="ours", calibration=calibration)


def pair(small_terrain, layers, a=(20.0, 20.0), b=(90.0, 90.0)) -> tuple[np.ndarray, np.ndarray]:
    return (np.array([*a, float(layers.middle(*a))]), np.array([*b, float(layers.middle(*b))]))


def test_single_unguarded_is_exactly_plan_to_goal(policy, renderer, small_terrain, layers) -> None:
    start, goal = pair(small_terrain, layers)
    path, _, _ = policy.plan_to_goal(renderer, start, goal)
    result = make(policy, renderer, small_terrain, layers, "none").run(start, goal, single=True)
    np.testing.assert_allclose(result.path.positions, path.positions)
    np.testing.assert_allclose(result.path.quaternions_wxyz, path.quaternions_wxyz, atol=1e-12)
    assert result.plans == 1 and not result.reached_goal


def test_raw_rollout_stops_where_it_hits_the_hill(policy, renderer, small_terrain, layers) -> None:
    start, goal = pair(small_terrain, layers)
    result = make(policy, renderer, small_terrain, layers, "none").run(start, goal)
    assert not result.reached_goal and not result.path.feasible
    assert result.path.reason.startswith("the path goes under the terrain") and "m along the path" in result.path.reason
    assert verify_path(result.path.positions, small_terrain).min_clearance_m < 0
    assert result.repairs.plans_changed == 0


def test_map_guard_goes_over_the_hill_to_the_goal(policy, renderer, small_terrain, layers) -> None:
    start, goal = pair(small_terrain, layers)
    result = make(policy, renderer, small_terrain, layers, "map").run(start, goal)
    assert result.reached_goal and result.path.feasible, result.path.reason
    p = result.path.positions
    np.testing.assert_allclose(p[-1], goal, atol=1e-6)
    check = verify_path(p, small_terrain, EXPERT, layers)
    assert check.safe and check.between_layers
    assert dynamic_infeasible_share(p, EXPERT.turn_radius_m, EXPERT.max_climb_rad) == 0.0
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    # sampled every 0.15 m of the Owen curves, like the expert's paths; a lift at the steepest climb
    # stretches a step by up to 1 / cos(0.6)
    assert np.median(steps) == pytest.approx(EXPERT.step_m, rel=1e-3)
    assert steps.max() <= EXPERT.step_m / np.cos(EXPERT.max_climb_rad) + 1e-6
    r = result.repairs
    assert r.plans == result.plans >= 2 and r.plans_changed >= 1 and r.waypoints_lifted >= 1
    assert r.max_height_added_m > 5.0 and r.mean_height_added_m > 0
    assert len(result.path.quaternions_wxyz) == len(p)
    assert verify_path(result.raw, small_terrain).min_clearance_m < 0  # what the policy itself proposed


def test_onboard_guard_flies_a_flyable_path(policy, renderer, small_terrain, layers) -> None:
    start, goal = pair(small_terrain, layers, (10.0, 110.0), (110.0, 110.0))
    result = make(policy, renderer, small_terrain, layers, "onboard").run(start, goal)
    assert result.steps and result.repairs.plans == result.plans
    p = result.path.positions
    assert dynamic_infeasible_share(p, EXPERT.turn_radius_m, EXPERT.max_climb_rad) == 0.0
    assert result.reached_goal or result.path.reason


def test_each_guard_commits_its_own_stretch_of_a_plan(policy, renderer, small_terrain, layers) -> None:
    """The map guard flies 30 m of each plan; the onboard guard its calibration's step (the shipped
    table's 10 m: its predictions are trusted nearest), whatever that table says, or on to the plan's
    first waypoint where the curve to it is longer."""
    from dataclasses import replace

    from models.flight.calibration import shipped_calibration

    start, goal = pair(small_terrain, layers, (10.0, 110.0), (110.0, 110.0))
    shipped = shipped_calibration()
    for guard, calibration, stretch in (("map", shipped, RolloutConfig().execute_m), ("onboard", shipped, 10.0),
                                        ("onboard", replace(shipped, execute_m=20.0), 20.0)):
        result = make(policy, renderer, small_terrain, layers, guard, calibration=calibration).run(start, goal)
        assert len(result.steps) >= 3, result.path.reason
        for step in result.steps[:-1]:  # the last may fly a plan's end to the goal
            flown = float(np.linalg.norm(np.diff(step.positions, axis=0), axis=1).sum())
            at_waypoint = np.hypot(*(step.raw[1:, :2] - step.positions[-1, :2]).T).min() < 0.2
            assert stretch - 0.2 <= flown <= stretch + 1e-6 or (guard == "onboard" and at_waypoint), (guard, flown)
        if guard == "onboard" and stretch == 10.0:  # the untrained policy's first curve is longer than 10 m
            assert max(float(np.linalg.norm(np.diff(s.positions, axis=0), axis=1).sum()) for s in result.steps) > 11.0


def test_gives_up_after_max_plans(policy, renderer, small_terrain, layers) -> None:
    start, goal = pair(small_terrain, layers, (10.0, 10.0), (110.0, 110.0))
    result = make(policy, renderer, small_terrain, layers, "map", max_plans=2).run(start, goal)
    assert not result.reached_goal and not result.path.feasible
    assert result.path.reason.startswith("gave up after 2 plans") and "m from the goal" in result.path.reason
    assert len(result.path.positions) > 2  # what it flew
    # counted in 30 m steps: the onboard guard's 10 m steps get three plans for each
    result = make(policy, renderer, small_terrain, layers, "onboard", max_plans=2).run(start, goal)
    assert result.path.reason.startswith("gave up after 6 plans"), result.path.reason


def test_past_its_budget_a_rollout_returns_what_it_has(policy, renderer, small_terrain, layers) -> None:
    """The budget runs out while the first plan is flown (its plan_at waits past the deadline after
    planning): the rollout stops there, infeasible, with what it has and why."""
    import time

    deadline = time.perf_counter() + 5.0

    def slow_plan_at(position, goal):
        made = (*policy.plan_to_goal(renderer, position, goal), 0.0)
        time.sleep(max(0.0, deadline - time.perf_counter()) + 0.01)
        return made

    start, goal = pair(small_terrain, layers, (10.0, 10.0), (110.0, 110.0))
    rollout = Rollout(slow_plan_at, small_terrain, EXPERT, guard="map", layers=layers, name="ours")
    result = rollout.run(start, goal, deadline=deadline)
    assert result.plans == 1 and not result.reached_goal and not result.path.feasible
    assert result.path.reason.startswith("ran out of its time budget after 1 plans")
    assert len(result.path.positions) > 100  # the 30 m it flew, sampled every 0.15 m


def test_the_map_guard_refuses_a_goal_outside_the_band(policy, renderer, small_terrain, layers) -> None:
    start, goal = pair(small_terrain, layers)
    goal[2] = float(layers.upper.elevation(goal[0], goal[1])) + 10.0
    result = make(policy, renderer, small_terrain, layers, "map").run(start, goal)
    assert not result.steps and not result.path.feasible
    assert "outside the elevation layers" in result.path.reason


def test_bad_settings_are_refused(policy, renderer, small_terrain, layers) -> None:
    with pytest.raises(NoeError, match="guard must be one of"):
        make(policy, renderer, small_terrain, layers, "wings")
    with pytest.raises(NoeError, match="execute_m must be positive"):
        RolloutConfig(execute_m=0.0)
