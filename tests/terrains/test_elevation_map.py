"""Bilinear lookup against values worked out by hand, clamping and shapes."""

from __future__ import annotations

import numpy as np
import pytest

from terrains import ElevationMap, NoeError


@pytest.fixture()
def tiny() -> ElevationMap:
    # nodes at x = 0, 2, 4 (columns) and y = 0, 2 (rows); row 0 is the south edge
    return ElevationMap(np.array([[0.0, 1.0, 5.0], [2.0, 4.0, 3.0]], dtype=np.float32), 2.0)


def test_bilinear_hand_computed(tiny: ElevationMap) -> None:
    assert tiny.elevation(0.0, 0.0) == 0.0
    assert tiny.elevation(2.0, 2.0) == 4.0
    # centre of the west cell: mean of its four corners
    assert tiny.elevation(1.0, 1.0) == pytest.approx((0 + 1 + 2 + 4) / 4)
    # x = 3 (half-way between columns 1 and 2), y = 0.5 (a quarter of the way north)
    south, north = (1 + 5) / 2, (4 + 3) / 2
    assert tiny.elevation(3.0, 0.5) == pytest.approx(0.75 * south + 0.25 * north)
    # on the east edge, three quarters north
    assert tiny.elevation(4.0, 1.5) == pytest.approx(0.25 * 5 + 0.75 * 3)


def test_bilinear_clamps_outside_and_keeps_shapes(tiny: ElevationMap) -> None:
    assert tiny.elevation(-10.0, -10.0) == 0.0
    assert tiny.elevation(100.0, 100.0) == 3.0
    assert tiny.elevation(1.0, -3.0) == pytest.approx(0.5)
    z = tiny.elevation(np.zeros((2, 3)), np.array([0.0, 1.0, 2.0]))
    assert z.shape == (2, 3)
    np.testing.assert_allclose(z[0], [0.0, 1.0, 2.0])
    assert isinstance(tiny.elevation(1, 1), float)


def test_bilinear_matches_a_plane_exactly() -> None:
    x = np.arange(11) * 0.5
    gx, gy = np.meshgrid(x, x)
    emap = ElevationMap((3.0 + 0.5 * gx - 2.0 * gy).astype(np.float32), 0.5)
    rng = np.random.default_rng(1)
    px, py = rng.random(1000) * 5, rng.random(1000) * 5
    np.testing.assert_allclose(emap.elevation(px, py), 3.0 + 0.5 * px - 2.0 * py, atol=1e-5)


def test_contains_and_extent(tiny: ElevationMap) -> None:
    assert tiny.size_m == (4.0, 2.0)
    assert tiny.contains(4.0, 2.0) and not tiny.contains(4.01, 1.0)
    np.testing.assert_array_equal(tiny.contains(np.array([0.0, np.nan]), np.array([0.0, 0.0])), [True, False])


@pytest.mark.parametrize(
    "grid",
    [np.zeros((1, 5)), np.array([[0.0, np.nan], [1.0, 2.0]]), np.zeros((2, 2, 2))],
)
def test_bad_grids(grid: np.ndarray) -> None:
    with pytest.raises(NoeError):
        ElevationMap(grid, 1.0)


def test_bad_resolution() -> None:
    with pytest.raises(NoeError, match="resolution_m"):
        ElevationMap(np.zeros((3, 3)), -1.0)
