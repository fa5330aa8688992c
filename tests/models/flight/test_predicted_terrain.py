"""What the onboard guard knows of the ground: the policy's predictions, fused over a flight."""

from __future__ import annotations

import math

import numpy as np
import pytest

from models.flight.calibration import ErrorModel, OnboardCalibration
from models.flight.predicted_terrain import PredictedTerrain, depth_points, elevation_points

FLAT = ErrorModel((0.0, 100.0), (0.0, 0.0), (1.0, 1.0))
"""No bias, sigma 1 m at every range."""


def calibration(depth: ErrorModel = FLAT, elevation: ErrorModel = FLAT) -> OnboardCalibration:
    return OnboardCalibration(depth, elevation, k_sigma=1.0, confidence=0.84)


def test_views_of_a_cell_fuse_into_an_inverse_variance_mean() -> None:
    growing = ErrorModel((0.0, 100.0), (0.0, 0.0), (1.0, 3.0))  # sigma 1 m near, 3 m at 100 m
    terrain = PredictedTerrain((20.0, 20.0), calibration=calibration(depth=growing))
    here = np.array([[5.0, 5.0]])
    terrain.add_points(np.array([[5.0, 5.0, 10.0]]), np.array([100.0]), growing)  # far: sigma 3
    assert terrain.upper(here, 0.0) == pytest.approx([10.0]) and terrain.upper(here, 1.0) == pytest.approx([13.0])
    terrain.add_points(np.array([[5.0, 5.0, 4.0]]), np.array([0.0]), growing)  # near: sigma 1, nine times the weight
    assert terrain.upper(here, 0.0) == pytest.approx([(10.0 / 9 + 4.0) / (1 / 9 + 1)])
    assert terrain.upper(here, 1.0) - terrain.upper(here, 0.0) == pytest.approx([1 / math.sqrt(1 / 9 + 1)])
    assert np.isneginf(terrain.upper(np.array([[15.0, 15.0], [50.0, 5.0]]), 1.0)).all()  # unseen; off the grid


def test_the_pixels_of_one_view_in_a_cell_are_one_measurement_and_the_bias_is_taken_off() -> None:
    biased = ErrorModel((0.0, 100.0), (2.0, 2.0), (1.0, 1.0))  # predictions 2 m too high
    terrain = PredictedTerrain((20.0, 20.0), calibration=calibration(depth=biased))
    points = np.array([[4.2, 4.2, 9.0], [5.5, 5.5, 13.0], [5.0, 4.8, 11.0]])  # one cell, mean 11
    terrain.add_points(points, np.full(3, 20.0), biased)
    assert terrain.upper(np.array([[5.0, 5.0]]), 1.0) == pytest.approx([11.0 - 2.0 + 1.0])  # sigma 1, not 1 / sqrt(3)


def test_upper_is_the_highest_within_one_cell() -> None:
    terrain = PredictedTerrain((20.0, 20.0), calibration=calibration())
    terrain.add_points(np.array([[1.0, 1.0, 0.0], [3.0, 1.0, 4.0]]), np.zeros(2), FLAT)  # cells (0, 0), (0, 1)
    xy = np.array([[1.0, 1.0], [1.0, 3.0], [5.0, 1.0], [7.0, 1.0], [1.0, 5.0]])
    assert terrain.upper(xy, 0.0).tolist()[:3] == [4.0, 4.0, 4.0]  # the higher neighbour, diagonals too
    assert np.isneginf(terrain.upper(xy, 0.0)[3:]).all()  # two cells off: nothing known
    assert terrain.upper(xy[:1], 2.0) == pytest.approx([6.0])  # sigma 1 m


def test_elevation_points_carry_their_range_from_the_plan() -> None:
    points, range_m = elevation_points(np.array([[[3.0, 4.0], [6.0, 8.0]]]), np.array([[1.0, 2.0]]), np.zeros(3))
    assert points.tolist() == [[3.0, 4.0, 1.0], [6.0, 8.0, 2.0]] and range_m.tolist() == [5.0, 10.0]


def test_predicted_terrain_from_a_rendered_depth_image(small_terrain) -> None:
    """The real renderer's depth, back-projected: the cells ahead hold the map's heights."""
    from terrains.camera import CameraConfig, quaternion_from_euler
    from terrains.rendering import TerrainRenderer

    position, yaw = np.array([10.0, 110.0, 22.0]), -0.1  # over the gentle slope, a clear view ahead
    camera = CameraConfig(width=64, height=64)
    with TerrainRenderer(small_terrain, camera) as renderer:
        images = renderer.render(position, quaternion_from_euler(0.0, 0.0, yaw))
    points, range_m = depth_points(images.depth_m, position, yaw, camera.fov_deg)
    assert len(points) == len(range_m) and (range_m > 20.0).all()  # the nearest ground seen is ahead
    terrain = PredictedTerrain(small_terrain.size_m, calibration=calibration())
    terrain.add_depth(images.depth_m, position, yaw, camera.fov_deg)
    ahead = position[:2] + np.outer(np.linspace(25, 45, 5), [math.cos(yaw), math.sin(yaw)])
    truth = np.asarray(small_terrain.elevation(ahead[:, 0], ahead[:, 1]))
    assert terrain.upper(ahead, 0.0) == pytest.approx(truth, abs=0.5)  # true depth: the map, to within a cell
    assert terrain.upper(ahead, 1.0) == pytest.approx(terrain.upper(ahead, 0.0) + 1.0)
    behind = terrain.upper(position[None, :2] - [[30.0, 0.0]], 1.0)
    assert np.isneginf(behind).all()  # nothing seen behind the camera
