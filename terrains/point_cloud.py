"""The terrain as a point cloud, the paper's representation ``T = {(x_i, y_i, z_i)}``.

An elevation map becomes one point per node. A point cloud becomes an elevation map by binning
points into the cells of a node grid (each node takes the highest point that falls within half a
cell of it: the conservative choice for clearance) and filling nodes that got no point from
their nearest filled neighbour. A map's own cloud therefore comes back exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .dem import fill_nodata
from .elevation_map import MAX_CELLS, ElevationMap, TerrainError


@dataclass(frozen=True, eq=False)
class PointCloud:
    """Terrain surface samples in the map frame."""

    points: np.ndarray
    """(N, 3) float64 x, y, z in metres."""

    def __post_init__(self) -> None:
        p = np.asarray(self.points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
            raise TerrainError(f"a point cloud is a non-empty (N, 3) array, got shape {p.shape}")
        if not np.isfinite(p).all():
            raise TerrainError("point cloud contains NaN or infinite coordinates")
        p.setflags(write=False)
        object.__setattr__(self, "points", p)

    @classmethod
    def from_elevation_map(cls, emap: ElevationMap) -> PointCloud:
        """One point per node of the map."""
        x, y = emap.grid_xy()
        gx, gy = np.meshgrid(x, y)
        return cls(np.column_stack([gx.ravel(), gy.ravel(), emap.elevations.ravel().astype(np.float64)]))

    def to_elevation_map(self, resolution_m: float) -> ElevationMap:
        """Bin into a node grid from the cloud's south-west corner; the highest point wins a node."""
        if not (np.isfinite(resolution_m) and resolution_m > 0):
            raise TerrainError(f"resolution_m must be a positive number, got {resolution_m}")
        p = self.points
        lo = p[:, :2].min(axis=0)
        ij = np.rint((p[:, :2] - lo) / resolution_m).astype(np.int64)  # (N, 2) column, row
        nx, ny = ij.max(axis=0) + 1
        if nx * ny > MAX_CELLS:
            raise TerrainError(f"resolution_m {resolution_m} makes a {ny}x{nx} grid, over the limit of {MAX_CELLS:,}")
        if nx < 2 or ny < 2:
            raise TerrainError(f"the cloud spans less than one cell of {resolution_m} m along x or y")
        z = np.full(ny * nx, -np.inf)
        np.maximum.at(z, ij[:, 1] * nx + ij[:, 0], p[:, 2])
        z = z.reshape(ny, nx)
        return ElevationMap(fill_nodata(z, np.isfinite(z), "point cloud").astype(np.float32), resolution_m)
