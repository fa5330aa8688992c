"""The guard strategies and their pieces: the slope-limited profile fit, the band, the mode choice."""

from __future__ import annotations

import math

import numpy as np
import pytest

from models.flight.guard import (
    GUARDS,
    Guard,
    MapGuard,
    OnboardGuard,
    Repairs,
    band,
    choose_mode,
    fit_profile,
    guard_waypoints,
    make_guard,
)
from terrains import ElevationLayers, NoeError

SLOPE = math.tan(0.6)


def test_fit_profile_lifts_over_a_ridge_within_the_slope() -> None:
    s = np.linspace(0, 100, 1001)
    z = np.full_like(s, 20.0)
    floor = 20.0 + 15.0 * np.exp(-((s - 60) ** 2) / 20.0)  # a ridge the level path runs into
    out = fit_profile(s, z, floor, np.full_like(s, np.inf), SLOPE)
    assert (out >= floor - 1e-9).all()
    assert np.abs(np.diff(out) / np.diff(s)).max() <= SLOPE + 1e-9
    assert out[0] == pytest.approx(20.0)
    assert out[-1] == pytest.approx(20.0)  # back down where nothing holds it up
    far = s < 30  # lifted only where it must be, as little as the slope allows
    assert np.allclose(out[far], 20.0)


def test_fit_profile_pins_the_start_and_the_end() -> None:
    s = np.linspace(0, 20, 201)
    z = np.linspace(10.0, 12.0, len(s))
    floor = np.full_like(s, 18.0)  # wants 8 m more everywhere
    out = fit_profile(s, z, floor, np.full_like(s, np.inf), SLOPE, pin_end=True)
    assert out[0] == pytest.approx(10.0) and out[-1] == pytest.approx(12.0)
    assert np.abs(np.diff(out) / np.diff(s)).max() <= SLOPE + 1e-9
    assert out.max() > 15.0


def test_fit_profile_lowers_under_the_ceiling_but_lifting_wins() -> None:
    s = np.linspace(0, 60, 601)
    z = np.full_like(s, 30.0)
    ceiling = np.full_like(s, 25.0)
    floor = np.full_like(s, 15.0)
    out = fit_profile(s, z, floor, ceiling, SLOPE)
    assert out[0] == pytest.approx(30.0) and out[-1] == pytest.approx(25.0)
    assert (out[s > 10] <= 25.0 + 1e-9).all()
    both = fit_profile(s, z, np.full_like(s, 28.0), ceiling, SLOPE)  # floor above the ceiling
    assert (both[s > 5] >= 28.0 - 1e-9).all()


def test_guard_waypoints_counts() -> None:
    z, lifted, lowered = guard_waypoints(np.array([5.0, 20.0, 40.0]), np.full(3, 10.0), np.full(3, 30.0))
    assert list(z) == [10.0, 20.0, 30.0] and (lifted, lowered) == (1, 1)


def test_band_is_the_layers_inside_the_margin(small_terrain) -> None:
    layers = ElevationLayers.build(small_terrain, 5.0, 15.0)
    lo, hi = band(layers, np.array([[30.0, 40.0], [80.0, 80.0]]), 0.25)
    assert lo == pytest.approx(layers.lower.elevation(np.array([30.0, 80.0]), np.array([40.0, 80.0])) + 0.25)
    assert hi == pytest.approx(layers.upper.elevation(np.array([30.0, 80.0]), np.array([40.0, 80.0])) - 0.25)


def test_choose_mode_prefers_modes_predicted_clear() -> None:
    modes = np.zeros((3, 4, 3))
    modes[..., 2] = [[10.0], [20.0], [30.0]]
    ground = np.full((3, 4), 15.0)
    assert choose_mode(modes, np.array([0.1, 0.5, 0.3]), ground) == 2  # mode 0 is predicted under the ground
    assert choose_mode(modes, np.array([0.1, 0.5, 0.3]), ground - 10.0) == 0
    assert choose_mode(modes, np.array([0.1, 0.5, 0.3]), ground + 20.0) == 0  # none clear: lowest cost


def test_repairs_add_up() -> None:
    a = Repairs(plans=1, plans_changed=1, flown_m=10.0, height_added_m2=20.0, max_height_added_m=3.0)
    b = Repairs(plans=2, waypoints_lifted=4, flown_m=30.0, height_added_m2=20.0, max_height_added_m=1.0)
    total = a + b
    assert (total.plans, total.plans_changed, total.waypoints_lifted) == (3, 1, 4)
    assert total.max_height_added_m == 3.0 and total.mean_height_added_m == pytest.approx(1.0)


def guards(emap, layers) -> dict[str, Guard]:
    return {name: make_guard(name, emap=emap, layers=layers, clearance_m=5.0, band_margin_m=0.25,
                             onboard_k_sigma=1.0, fov_deg=90.0) for name in GUARDS}


def test_make_guard_builds_each_named_strategy(small_terrain) -> None:
    made = guards(small_terrain, ElevationLayers.build(small_terrain, 5.0, 15.0))
    assert {name: type(g) for name, g in made.items()} == {"none": Guard, "onboard": OnboardGuard, "map": MapGuard}
    assert [g.name for g in made.values()] == list(GUARDS)
    assert {name: g.repairs for name, g in made.items()} == {"none": False, "onboard": True, "map": True}
    with pytest.raises(NoeError, match="guard must be one of none, onboard, map, got 'wings'"):
        make_guard("wings", emap=small_terrain, layers=made["map"].layers, clearance_m=5.0, band_margin_m=0.25,
                   onboard_k_sigma=1.0, fov_deg=90.0)
    with pytest.raises(NoeError, match="MapGuard.margin_m must be non-negative"):
        MapGuard(small_terrain, made["map"].layers, -1.0)
    with pytest.raises(NoeError, match="OnboardGuard.k_sigma must be non-negative"):
        OnboardGuard(5.0, -0.1, 90.0)


def test_the_map_guard_keeps_the_band_and_drops_what_is_off_the_map(small_terrain) -> None:
    layers = ElevationLayers.build(small_terrain, 5.0, 15.0)
    guard = guards(small_terrain, layers)["map"]
    points = np.array([[-5.0, 10.0, 20.0], [30.0, 40.0, 20.0], [200.0, 40.0, 20.0], [80.0, 80.0, 20.0]])
    keep, floor, ceiling = guard.waypoint_band(points, None, final=False)
    assert keep.tolist() == [True, True, False, True]  # the pose stays, even off the map
    lo, hi = band(layers, points[[1, 3], :2], 0.25)
    assert floor.tolist() == lo.tolist() and ceiling.tolist() == hi.tolist()
    middle = np.array([60.0, 60.0, float(layers.middle(60.0, 60.0))])
    assert guard.refuse_goal(middle) is None
    high = middle + [0.0, 0.0, 20.0]
    refusal = guard.refuse_goal(high)
    assert refusal is not None and "outside the elevation layers" in refusal.reason


def test_the_onboard_guard_floors_the_predicted_ground(small_terrain) -> None:
    made = guards(small_terrain, ElevationLayers.build(small_terrain, 5.0, 15.0))
    guard = made["onboard"]
    points = np.array([[0.0, 0.0, 30.0], [10.0, 0.0, 30.0], [20.0, 0.0, 30.0]])
    keep, floor, ceiling = guard.waypoint_band(points, np.array([12.0, 14.0]), final=False)
    assert keep.all() and np.isinf(ceiling).all()
    assert floor == pytest.approx([12.0 + 5.0, 14.0 + 5.0])  # the margin is in the predicted ground already
    goal = np.array([[0.0, 0.0, 30.0], [10.0, 0.0, 30.0], [20.0, 0.0, 25.0]])  # the goal has no prediction
    _, floor, _ = guard.waypoint_band(goal, np.array([12.0]), final=True)
    assert floor == pytest.approx([17.0, 17.0])
    for name in ("none", "onboard"):  # no plan, no prediction: nothing to keep to
        _, floor, ceiling = made[name].waypoint_band(points, None, final=True)
        assert np.isneginf(floor).all() and np.isposinf(ceiling).all()
    assert made["none"].refuse_goal(points[-1] + [0.0, 0.0, 500.0]) is None


def test_the_onboard_guard_lifts_over_its_fused_ground_by_k_sigma_growing_with_range() -> None:
    from models.flight.calibration import ErrorModel, OnboardCalibration
    from models.flight.predicted_terrain import PredictedTerrain
    from models.policy.inference import PolicyPlan

    growing = ErrorModel((0.0, 100.0), (0.0, 0.0), (1.0, 3.0))
    memory = PredictedTerrain((200.0, 200.0), calibration=OnboardCalibration(growing, growing, 2.0, 0.95))
    modes = np.zeros((2, 3, 3))
    modes[..., 0] = [10.0, 50.0, 90.0]  # waypoints ahead along x, from the pose at (0, 21)
    modes[..., 1] = 21.0
    modes[..., 2] = [[12.0], [30.0]]  # mode 0 low, mode 1 high
    plan = PolicyPlan(modes[0], modes, np.array([0.1, 0.5]), 0, np.full((2, 3), 10.0),
                      log_depth=np.full((8, 8), 1.0), inference_ms=1.0, log_depth_scale=10.0)  # all sky
    guard = OnboardGuard(5.0, 2.0, 90.0)
    mode, ground, terrain = guard.choose(plan, np.array([0.0, 21.0, 20.0]), 0.0, memory)
    assert terrain is memory
    sigma = np.interp([10.0, 50.0, 90.0], [0.0, 100.0], [1.0, 3.0])  # both modes in a cell: one view, one measurement
    assert ground == pytest.approx(np.tile(10.0 + 2.0 * sigma, (2, 1)))  # the margin grows with range
    assert mode == 1  # mode 0 runs under the predicted ground plus its margin: the clear one is flown
