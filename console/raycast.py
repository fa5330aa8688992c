"""Where a click lands on the terrain: a ray against the heightfield.

viser's click events give a ray (origin and direction in world coordinates), not a point, and
the browser's mesh is a decimated copy of the grid. So the console intersects the ray with the
full-resolution elevation map itself: clip the ray to the map's bounding box, march along it in
steps of half a grid cell, and bisect the first step that ends under the terrain. Half a cell
cannot step over a ridge the bilinear surface has (it is linear along each cell edge), and the
whole march is a few thousand vectorised lookups — about a millisecond for an 820 m map.
"""

from __future__ import annotations

import numpy as np

from terrains import ElevationMap

BISECTION_STEPS = 30
"""Halvings of the bracketing step: 0.5 m / 2**30 is far below any useful precision."""


def clip_ray_to_box(
    origin: np.ndarray, direction: np.ndarray, lower: np.ndarray, upper: np.ndarray
) -> tuple[float, float] | None:
    """The parameter interval [t0, t1] (t >= 0) of ``origin + t * direction`` inside the box.

    The slab method; ``None`` when the ray misses the box or points away from it.
    """
    t0, t1 = 0.0, np.inf
    for axis in range(3):
        d = direction[axis]
        if abs(d) < 1e-12:
            if not lower[axis] <= origin[axis] <= upper[axis]:
                return None
            continue
        ta = (lower[axis] - origin[axis]) / d
        tb = (upper[axis] - origin[axis]) / d
        t0 = max(t0, min(ta, tb))
        t1 = min(t1, max(ta, tb))
    return (float(t0), float(t1)) if t0 <= t1 else None


def intersect_heightfield(
    emap: ElevationMap, origin: np.ndarray | tuple, direction: np.ndarray | tuple
) -> np.ndarray | None:
    """The first point where the ray meets the terrain, (3,) world metres, or ``None``.

    ``None`` means the ray misses the map (it passes over it or points at the sky). A ray that
    enters the map's box already under the terrain (through the side of the box) hits at its
    entry point.
    """
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    norm = np.linalg.norm(d)
    if not (np.isfinite(o).all() and np.isfinite(norm) and norm > 0):
        return None
    d = d / norm
    sx, sy = emap.size_m
    interval = clip_ray_to_box(o, d, np.array([0.0, 0.0, emap.z_min]), np.array([sx, sy, emap.z_max]))
    if interval is None:
        return None
    t0, t1 = interval
    step = 0.5 * emap.resolution_m
    t = np.append(np.arange(t0, t1, step), t1)
    points = o + t[:, None] * d
    below = points[:, 2] <= emap.elevation(points[:, 0], points[:, 1])
    if not below.any():
        return None
    k = int(np.argmax(below))
    if k == 0:
        return points[0]
    return _bisect(emap, o, d, float(t[k - 1]), float(t[k]))


def _bisect(emap: ElevationMap, o: np.ndarray, d: np.ndarray, t_above: float, t_below: float) -> np.ndarray:
    """Narrow [t_above, t_below] (ray above, then under the terrain) down to the crossing."""
    for _ in range(BISECTION_STEPS):
        t = 0.5 * (t_above + t_below)
        p = o + t * d
        if p[2] <= emap.elevation(p[0], p[1]):
            t_below = t
        else:
            t_above = t
    p = o + t_below * d
    return np.array([p[0], p[1], emap.elevation(p[0], p[1])])
