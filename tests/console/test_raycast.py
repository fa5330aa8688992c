"""The click ray against the heightfield: exact on flat ground, the *first* hit on hills."""

from __future__ import annotations

import numpy as np
import pytest

from console.raycast import clip_ray_to_box, intersect_heightfield


def test_vertical_ray_hits_flat_ground_below_origin(flat_terrain):
    hit = intersect_heightfield(flat_terrain, (37.3, 61.9, 500.0), (0.0, 0.0, -1.0))
    assert hit is not None
    np.testing.assert_allclose(hit, [37.3, 61.9, 10.0], atol=1e-6)


def test_oblique_ray_on_flat_ground_matches_plane_intersection(flat_terrain):
    origin = np.array([-40.0, 20.0, 70.0])
    direction = np.array([1.0, 0.5, -0.6])
    hit = intersect_heightfield(flat_terrain, origin, direction)
    t = (10.0 - origin[2]) / direction[2]
    np.testing.assert_allclose(hit, origin + t * direction, atol=1e-6)


def test_unnormalised_direction_gives_the_same_point(small_terrain):
    a = intersect_heightfield(small_terrain, (-30.0, -20.0, 90.0), (1.0, 0.8, -1.0))
    b = intersect_heightfield(small_terrain, (-30.0, -20.0, 90.0), (10.0, 8.0, -10.0))
    assert a is not None
    np.testing.assert_allclose(a, b, atol=1e-6)


@pytest.mark.parametrize(
    "origin, direction",
    [
        ((50.0, 50.0, 200.0), (0.0, 0.0, 1.0)),  # looking at the sky
        ((-500.0, 50.0, 200.0), (1.0, 0.0, 0.0)),  # passes high over the map
        ((50.0, 50.0, 200.0), (1.0, 0.0, -0.1)),  # leaves the map before reaching the ground
        ((500.0, 500.0, 20.0), (1.0, 1.0, 0.0)),  # points away from the map
        ((50.0, 50.0, 200.0), (0.0, 0.0, 0.0)),  # degenerate direction
        ((np.nan, 50.0, 200.0), (0.0, 0.0, -1.0)),
    ],
)
def test_rays_that_miss_return_none(flat_terrain, origin, direction):
    assert intersect_heightfield(flat_terrain, origin, direction) is None


def test_hit_is_on_the_surface_and_the_first_crossing(small_terrain):
    """Random camera rays: the hit lies on the terrain, and no point before it is underground."""
    rng = np.random.default_rng(3)
    hits = 0
    for _ in range(40):
        origin = np.array([rng.uniform(-60, 180), rng.uniform(-60, 180), rng.uniform(40, 120)])
        target = np.array([rng.uniform(0, 120), rng.uniform(0, 120), 0.0])
        hit = intersect_heightfield(small_terrain, origin, target - origin)
        if hit is None:
            continue
        hits += 1
        assert hit[2] == pytest.approx(small_terrain.elevation(hit[0], hit[1]), abs=1e-9)
        before = origin + np.linspace(0.0, 0.999, 4000)[:, None] * (hit - origin)
        inside = small_terrain.contains(before[:, 0], before[:, 1])
        ground = small_terrain.elevation(before[inside, 0], before[inside, 1])
        assert np.all(before[inside, 2] >= ground - 1e-3)
    assert hits > 30


def test_grazing_ray_stops_at_the_hill_not_behind_it(small_terrain):
    """A low ray toward the 30 m hill at (84, 84) hits its near flank, not the ground beyond."""
    origin = np.array([20.0, 84.0, 12.0])
    hit = intersect_heightfield(small_terrain, origin, (1.0, 0.0, 0.0))
    assert hit is not None
    assert 40.0 < hit[0] < 84.0
    assert hit[2] == pytest.approx(12.0, abs=1e-6)


def test_clip_ray_to_box_slabs():
    lower, upper = np.zeros(3), np.ones(3)
    assert clip_ray_to_box(np.array([-1.0, 0.5, 0.5]), np.array([1.0, 0.0, 0.0]), lower, upper) == (1.0, 2.0)
    assert clip_ray_to_box(np.array([0.5, 0.5, 0.5]), np.array([0.0, 0.0, 1.0]), lower, upper) == (0.0, 0.5)
    assert clip_ray_to_box(np.array([-1.0, 2.0, 0.5]), np.array([1.0, 0.0, 0.0]), lower, upper) is None
