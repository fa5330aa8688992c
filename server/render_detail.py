"""How much mesh detail the server's policy cameras need: a sub-pixel rule measured on the map.

:class:`terrains.rendering.TerrainRenderer` (the renderer ``noe collect`` made the training
images with) uses a coarser level of a terrain tile where its cells look at most ``lod_pixels``
pixels wide; the default, 1, is safe for any terrain. What a coarser mesh changes in an image,
though, is its *height error*: on smooth hills a 4 m cell is centimetres off the 1 m map. So the
server measures, once per terrain, the largest height error of every level against the map
(:func:`level_error_m`), and takes the largest ``lod_pixels`` at which that error, seen from
wherever the level is shown, still subtends at most one pixel:

    level used at distance d  <=>  cell_m <= lod_pixels * pixel_rad * d
    its error in pixels       <=   error_m / (pixel_rad * d)  <=  lod_pixels * error_m / cell_m

so ``lod_pixels = min over levels of cell_m / error_m`` keeps every silhouette within a pixel of
the full-resolution image (never below the training renderer's own setting). On the default
terrain that is about 3, and a render costs a third of the training setting's (the benchmark
measures both and the difference of their images).
"""

from __future__ import annotations

import typing
from typing import Literal

import numpy as np

from terrains.elevation_map import ElevationMap
from terrains.errors import NoeError, alternatives

RenderMode = Literal["subpixel", "training", "full"]
"""Policy cameras' mesh detail: within a pixel of the map (:func:`sub_pixel_lod_pixels`, fastest), the
training renderer's, or every cell."""
RENDER_MODES: tuple[RenderMode, ...] = typing.get_args(RenderMode)

MAX_LOD_PIXELS = 8.0
"""Upper bound, for a map so smooth that its errors vanish."""


def level_error_m(emap: ElevationMap, step: int) -> float:
    """Largest |map - bilinear through every ``step``-th node| over the map, metres."""
    from scipy.ndimage import map_coordinates

    ny, nx = emap.shape
    rows, cols = _lattice(ny, step), _lattice(nx, step)
    coarse = emap.elevations[np.ix_(rows, cols)].astype(np.float64)
    r = np.interp(np.arange(ny), rows, np.arange(len(rows)))
    c = np.interp(np.arange(nx), cols, np.arange(len(cols)))
    rr, cc = np.meshgrid(r, c, indexing="ij")
    return float(np.abs(map_coordinates(coarse, [rr, cc], order=1) - emap.elevations).max())


def _lattice(n: int, step: int) -> np.ndarray:
    idx = np.arange(0, n, step)
    return idx if idx[-1] == n - 1 else np.append(idx, n - 1)


def sub_pixel_lod_pixels(emap: ElevationMap) -> float:
    """The largest ``lod_pixels`` whose height error stays within one pixel on this map."""
    from terrains.render_scene import LOD_STEPS
    from terrains.rendering import LOD_PIXELS

    ratios = []
    for step in LOD_STEPS[1:]:
        if step >= min(emap.shape):
            break
        error = level_error_m(emap, step)
        ratios.append(step * emap.resolution_m / error if error > 0 else MAX_LOD_PIXELS)
    return float(np.clip(min(ratios, default=LOD_PIXELS), LOD_PIXELS, MAX_LOD_PIXELS))


def lod_pixels_for(emap: ElevationMap, mode: str) -> float:
    """The policy renderers' ``lod_pixels`` in render mode ``mode`` on this map."""
    from terrains.rendering import LOD_PIXELS

    if mode == "subpixel":
        return sub_pixel_lod_pixels(emap)
    if mode == "training":
        return LOD_PIXELS
    if mode == "full":
        return 0.0
    raise NoeError(f"render mode must be {alternatives(RENDER_MODES)}, got {mode!r}")
