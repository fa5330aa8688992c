"""The server's level of detail: as coarse as the map allows with every height within a pixel."""

from __future__ import annotations

import numpy as np

from server.render_detail import MAX_LOD_PIXELS, level_error_m, sub_pixel_lod_pixels
from terrains import ElevationMap
from terrains.render_scene import LOD_STEPS


def test_planes_have_no_level_error(flat_terrain: ElevationMap) -> None:
    x = np.arange(101, dtype=np.float32)
    ramp = ElevationMap(np.add.outer(0.3 * x, 0.1 * x), 1.0)  # bilinear reproduces a plane exactly
    assert level_error_m(ramp, 8) < 1e-4
    assert sub_pixel_lod_pixels(flat_terrain) == MAX_LOD_PIXELS


def test_every_level_stays_within_a_pixel(small_terrain: ElevationMap) -> None:
    lod_pixels = sub_pixel_lod_pixels(small_terrain)
    assert 1.0 <= lod_pixels < MAX_LOD_PIXELS
    for step in LOD_STEPS[1:]:
        if step < min(small_terrain.shape):
            cell = step * small_terrain.resolution_m
            assert lod_pixels * level_error_m(small_terrain, step) / cell <= 1.0 + 1e-9


def test_rough_terrain_keeps_the_training_detail() -> None:
    rng = np.random.default_rng(0)
    rough = ElevationMap(rng.normal(0.0, 5.0, (129, 129)).astype(np.float32), 1.0)
    assert sub_pixel_lod_pixels(rough) == 1.0  # never coarser than the renderer's own default
