"""Ground-truth collision cost of 3D points against the terrain (Loquercio et al. 2021, scaled).

The label for the policy's collision head. With ``d`` the distance from a point to the nearest
point of the terrain point cloud (one point per elevation-map node)::

    d < r_in            : 4 - 2 d^2 / r_in^2          (4 on the terrain, 2 at r_in)
    r_in <= d < r_out   : 2 (r_in - d) / (r_out - r_in) + 2   (falls linearly to 0 at r_out)
    d >= r_out          : 0

The form is continuous. Choices where agile_autonomy's quadrotor setting does not carry over:

- **Radii.** Theirs are 0.3 m and 0.8 m for a 0.2 m quadrotor among trees. We take
  ``r_out = 5 m``, the expert's minimum clearance (the lower elevation layer): a point the
  expert may fly at costs nothing, and the cost rises only where the expert would never go.
  ``r_in = 2 m``, about the half-span of a small aircraft, marks the zone where contact is
  imminent and the cost grows quadratically to its maximum.
- **Inside the terrain.** A point cloud of obstacles has free space on both sides; terrain is
  solid below its surface, where the nearest surface point can be far away. A point at or below
  ``Elevation(x, y)`` therefore costs the maximum, 4.

The cloud is the node grid, so the nearest point needs no KD-tree: a point's nearest node within
``r_out`` lies in a small window of nodes around it (13 x 13 at 1 m for 5 m), scanned offset by
offset over all points at once. Before that, a point higher than ``r_out`` above the highest node
within ``r_out`` horizontally (a max-filtered copy of the grid) is known to be farther than
``r_out`` from every node and is skipped: most points a planner asks about are such. This is
about 10x faster than a bounded scipy ``cKDTree`` query and needs no tree to build
(``tests/bench/bench_terrain.py``).
"""

from __future__ import annotations

import numpy as np

from .elevation_map import ElevationMap, TerrainError

MAX_COST = 4.0
"""The cost on (or under) the terrain surface."""


def collision_cost_of_distance(d: np.ndarray, r_in_m: float, r_out_m: float) -> np.ndarray:
    """Loquercio et al.'s piecewise cost of a distance ``d`` to the nearest obstacle point."""
    d = np.asarray(d, dtype=np.float64)
    inner = MAX_COST - 2.0 * d**2 / r_in_m**2
    outer = 2.0 * (r_in_m - d) / (r_out_m - r_in_m) + 2.0
    return np.where(d < r_in_m, inner, np.where(d < r_out_m, outer, 0.0))


class CollisionCost:
    """Collision cost of points against one terrain, its point cloud indexed once."""

    def __init__(self, emap: ElevationMap, r_in_m: float = 2.0, r_out_m: float = 5.0) -> None:
        if not (np.isfinite(r_in_m) and np.isfinite(r_out_m) and 0.0 < r_in_m < r_out_m):
            raise TerrainError(f"need 0 < r_in_m < r_out_m, got r_in_m={r_in_m}, r_out_m={r_out_m}")
        from scipy.ndimage import maximum_filter

        self.emap = emap
        """The terrain whose surface the cost measures against."""
        self.r_in_m = float(r_in_m)
        """Inside this distance the cost grows quadratically to 4."""
        self.r_out_m = float(r_out_m)
        """Beyond this distance the cost is 0."""
        reach = self.r_out_m / emap.resolution_m  # in cells
        half = int(np.ceil(reach + 0.5))
        di, dj = np.mgrid[-half : half + 1, -half : half + 1]
        # a point is within half a cell of its nearest node along each axis: these offsets cover its r_out disc
        gap2 = np.maximum(np.abs(di) - 0.5, 0.0) ** 2 + np.maximum(np.abs(dj) - 0.5, 0.0) ** 2
        keep = gap2 < reach**2
        self._offsets = np.column_stack([di[keep], dj[keep]])
        self._ceiling = maximum_filter(emap.elevations, size=2 * half + 1, mode="nearest")

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Distance from each point (..., 3) to the nearest cloud point; ``inf`` beyond ``r_out_m``."""
        p = self._points(points).reshape(-1, 3)
        ny, nx = self.emap.shape
        j = np.clip(np.rint(p[:, 0] / self.emap.resolution_m), 0, nx - 1).astype(np.intp)
        i = np.clip(np.rint(p[:, 1] / self.emap.resolution_m), 0, ny - 1).astype(np.intp)
        near = np.flatnonzero(p[:, 2] - self._ceiling[i, j] < self.r_out_m)
        d2 = np.full(len(p), np.inf)
        d2[near] = self._nearest_node_d2(p[near], i[near], j[near])
        d = np.sqrt(d2)
        d[d >= self.r_out_m] = np.inf
        return d.reshape(np.shape(points)[:-1])

    def _nearest_node_d2(self, p: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Squared distance from each point to the nearest node in its window (clamped to the grid)."""
        ny, nx = self.emap.shape
        res = self.emap.resolution_m
        flat = self.emap.elevations.reshape(-1)
        best = np.full(len(p), np.inf)
        for di, dj in self._offsets:
            qi = np.clip(i + di, 0, ny - 1)
            qj = np.clip(j + dj, 0, nx - 1)
            d2 = (qj * res - p[:, 0]) ** 2 + (qi * res - p[:, 1]) ** 2 + (flat[qi * nx + qj] - p[:, 2]) ** 2
            np.minimum(best, d2, out=best)
        return best

    def cost(self, points: np.ndarray) -> np.ndarray:
        """Cost in [0, 4] of each point (..., 3) in the map frame; shape (...)."""
        p = self._points(points)
        cost = collision_cost_of_distance(self.distance(p), self.r_in_m, self.r_out_m)
        below = p[..., 2] <= np.asarray(self.emap.elevation(p[..., 0], p[..., 1]))
        return np.where(below, MAX_COST, cost)

    @staticmethod
    def _points(points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64)
        if p.shape[-1:] != (3,):
            raise TerrainError(f"points must have shape (..., 3), got {p.shape}")
        if not np.isfinite(p).all():
            raise TerrainError("points contain NaN or infinite coordinates")
        return p
