"""What the onboard guard knows of the ground: the policy's predictions, fused over a flight."""

from __future__ import annotations

import math

import numpy as np

from models.flight.predicted_terrain import PredictedTerrain


def test_points_keep_the_highest_prediction_of_each_cell() -> None:
    terrain = PredictedTerrain((20.0, 20.0), cell_m=2.0)
    terrain.add_points(np.array([[5.0, 5.0, 3.0], [5.5, 5.5, 7.0], [5.0, 5.0, 4.0], [50.0, 5.0, 99.0]]))
    assert terrain.ground(np.array([[5.0, 5.0]])).tolist() == [7.0]  # the highest, a point off the grid left out
    assert terrain.ground(np.array([[7.0, 7.0]])).tolist() == [7.0]  # within one cell
    assert np.isneginf(terrain.ground(np.array([[15.0, 15.0]]))).all()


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

