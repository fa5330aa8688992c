"""The Loquercio et al. collision cost against a brute-force computation."""

from __future__ import annotations

import numpy as np
import pytest

from terrains import ElevationMap, NoeError
from terrains.collision import MAX_COST, CollisionCost, collision_cost_of_distance


def brute_force_cost(emap: ElevationMap, points: np.ndarray, r_in: float, r_out: float) -> np.ndarray:
    x, y = emap.grid_xy()
    gx, gy = np.meshgrid(x, y)
    cloud = np.column_stack([gx.ravel(), gy.ravel(), emap.elevations.ravel()])
    out = []
    for p in points:
        d = np.sqrt(((cloud - p) ** 2).sum(axis=1)).min()
        if p[2] <= emap.elevation(p[0], p[1]):
            out.append(4.0)
        elif d < r_in:
            out.append(4.0 - 2.0 * d * d / r_in**2)
        elif d < r_out:
            out.append(2.0 * (r_in - d) / (r_out - r_in) + 2.0)
        else:
            out.append(0.0)
    return np.array(out)


def test_matches_brute_force(small_terrain) -> None:
    rng = np.random.default_rng(0)
    xy = rng.uniform(-5.0, 125.0, (400, 2))
    z = small_terrain.elevation(xy[:, 0], xy[:, 1]) + rng.uniform(-1.0, 8.0, 400)
    pts = np.column_stack([xy, z])
    cost = CollisionCost(small_terrain, r_in_m=2.0, r_out_m=5.0)
    got = cost.cost(pts)
    np.testing.assert_allclose(got, brute_force_cost(small_terrain, pts, 2.0, 5.0), atol=1e-9)
    assert (got == 0).any() and ((got > 0) & (got < 2)).any() and ((got > 2) & (got < 4)).any()


def test_points_beside_a_summit_match_brute_force(small_terrain) -> None:
    # Near the highest node the max-filter shortcut is at its tightest: check it skips nothing near.
    i, j = np.unravel_index(np.argmax(small_terrain.elevations), small_terrain.shape)
    top = float(small_terrain.elevations[i, j])
    rng = np.random.default_rng(5)
    pts = np.column_stack([j + rng.uniform(-6, 6, 300), i + rng.uniform(-6, 6, 300), top + rng.uniform(-1, 6, 300)])
    got = CollisionCost(small_terrain).cost(pts)
    np.testing.assert_allclose(got, brute_force_cost(small_terrain, pts, 2.0, 5.0), atol=1e-9)
    assert (got > 0).mean() > 0.3 and (got == 0).any()


def test_profile_over_flat_ground(flat_terrain) -> None:
    cost = CollisionCost(flat_terrain, r_in_m=2.0, r_out_m=5.0)
    heights = np.array([0.0, 1.0, 2.0, 3.5, 5.0, 20.0])
    pts = np.column_stack([np.full(6, 50.0), np.full(6, 50.0), 10.0 + heights])
    np.testing.assert_allclose(cost.cost(pts), [4.0, 3.5, 2.0, 1.0, 0.0, 0.0])
    below = cost.cost(np.array([[50.0, 50.0, 0.0]]))  # 10 m under a flat surface: inside the ground
    assert below[0] == MAX_COST


def test_cost_is_continuous_and_monotone() -> None:
    d = np.linspace(0.0, 6.0, 6001)
    c = collision_cost_of_distance(d, 2.0, 5.0)
    assert c[0] == 4.0 and c[-1] == 0.0
    assert np.all(np.diff(c) <= 1e-12) and np.abs(np.diff(c)).max() < 0.01


def test_batched_shapes(small_terrain) -> None:
    cost = CollisionCost(small_terrain)
    pts = np.full((3, 10, 3), 60.0)
    assert cost.cost(pts).shape == (3, 10)
    assert cost.distance(np.array([[60.0, 60.0, 500.0]]))[0] == np.inf


def test_bad_inputs(small_terrain) -> None:
    with pytest.raises(NoeError, match="r_in_m"):
        CollisionCost(small_terrain, r_in_m=5.0, r_out_m=2.0)
    cost = CollisionCost(small_terrain)
    with pytest.raises(NoeError, match="shape"):
        cost.cost(np.zeros((4, 2)))
    with pytest.raises(NoeError, match="NaN"):
        cost.cost(np.array([[np.nan, 0.0, 0.0]]))
