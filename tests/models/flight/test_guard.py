"""The guard's pieces: the slope-limited profile fit, the band, the mode choice, predicted terrain."""

from __future__ import annotations

import math

import numpy as np
import pytest

from models.flight.guard import PredictedTerrain, Repairs, band, choose_mode, fit_profile, guard_waypoints
from terrains import ElevationLayers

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


def test_predicted_terrain_from_a_rendered_depth_image(small_terrain) -> None:
    """The real renderer's depth, back-projected: the cells ahead hold the map's heights (to a cell)."""
    from terrains.camera import CameraConfig, quaternion_from_euler
    from terrains.rendering import TerrainRenderer

    position, yaw = np.array([10.0, 110.0, 22.0]), -0.1  # over the gentle slope, a clear view ahead
    camera = CameraConfig(width=64, height=64)
    with TerrainRenderer(small_terrain, camera) as renderer:
        images = renderer.render(position, quaternion_from_euler(0.0, 0.0, yaw))
    terrain = PredictedTerrain(small_terrain.size_m)
    terrain.add_depth(images.depth_m, position, yaw, camera.fov_deg)
    ahead = position[:2] + np.outer(np.linspace(25, 45, 5), [math.cos(yaw), math.sin(yaw)])
    truth = np.asarray(small_terrain.elevation(ahead[:, 0], ahead[:, 1]))
    estimate = terrain.ground(ahead)
    assert np.isfinite(estimate).all()
    assert (estimate >= truth - 0.5).all() and (estimate <= truth + 3.0).all()  # the highest within a cell or two
    behind = terrain.ground(position[None, :2] - [[30.0, 0.0]])
    assert np.isneginf(behind).all()  # nothing seen behind the camera

