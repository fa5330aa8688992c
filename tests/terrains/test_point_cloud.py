"""Elevation map <-> point cloud, the paper's two terrain representations."""

from __future__ import annotations

import numpy as np
import pytest

from terrains import NoeError
from terrains.point_cloud import PointCloud


def test_round_trip_is_exact(small_terrain) -> None:
    cloud = PointCloud.from_elevation_map(small_terrain)
    assert cloud.points.shape == (121 * 121, 3)
    # a node's point is where the map says it is
    i, j = 37, 90
    np.testing.assert_allclose(cloud.points[i * 121 + j], [90.0, 37.0, small_terrain.elevations[i, j]])
    back = cloud.to_elevation_map(small_terrain.resolution_m)
    assert back.shape == small_terrain.shape
    assert back.elevations.tobytes() == small_terrain.elevations.tobytes()


def test_scattered_points_highest_wins_and_gaps_fill() -> None:
    pts = np.array([[0.0, 0.0, 1.0], [0.1, -0.2, 3.0], [2.0, 0.0, 5.0], [0.0, 2.0, 7.0], [2.0, 2.0, 9.0]])
    emap = PointCloud(pts).to_elevation_map(1.0)
    assert emap.shape == (3, 3)
    assert emap.elevations[0, 0] == 3.0  # two points in one node: the higher one
    assert emap.elevations[0, 2] == 5.0 and emap.elevations[2, 2] == 9.0
    assert emap.elevations[1, 1] in (3.0, 5.0, 7.0, 9.0)  # filled from a nearest neighbour


@pytest.mark.parametrize("points", [np.zeros((0, 3)), np.zeros((4, 2)), np.array([[0.0, 0.0, np.nan]])])
def test_bad_clouds(points: np.ndarray) -> None:
    with pytest.raises(NoeError):
        PointCloud(points)


def test_cloud_too_small_or_too_fine() -> None:
    cloud = PointCloud(np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 1.0]]))
    with pytest.raises(NoeError, match="less than one cell"):
        cloud.to_elevation_map(1.0)
    with pytest.raises(NoeError, match="over the limit"):
        PointCloud(np.array([[0.0, 0.0, 0.0], [1e4, 1e4, 1.0]])).to_elevation_map(1.0)
