"""The expert's two elevation layers, ``Elevation_min`` and ``Elevation_max``.

A state is valid when ``Elevation_min(x, y) <= z <= Elevation_max(x, y)``. Two ways to build a
layer ``clearance_m`` above the terrain:

- ``"euclidean"`` (default, as in ethz-asl/terrain-navigation): a sphere of radius ``clearance_m``
  swept over the terrain surface; each node takes the maximum over nodes q within the radius of
  ``h(q) + sqrt(d^2 - |p - q|^2)``. Every point on the layer is then at least ``clearance_m`` from
  the terrain in 3D, which a vertical offset does not guarantee on a steep slope (where the
  vertical offset leaves only ``clearance_m * cos(slope)`` of true clearance).
- ``"vertical"``: the plain offset ``h + clearance_m``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from .elevation_map import ElevationMap, TerrainError

ClearanceMode = Literal["euclidean", "vertical"]


def clearance_layer(emap: ElevationMap, clearance_m: float, mode: ClearanceMode = "euclidean") -> ElevationMap:
    """A layer ``clearance_m`` above the terrain, by sphere sweep or vertical offset."""
    if not (np.isfinite(clearance_m) and clearance_m >= 0):
        raise TerrainError(f"clearance must be a non-negative number of metres, got {clearance_m}")
    z = emap.elevations
    if mode == "vertical":
        return emap.with_elevations(z + np.float32(clearance_m))
    if mode != "euclidean":
        raise TerrainError(f"unknown clearance mode {mode!r}: use 'euclidean' or 'vertical'")
    reach = int(np.floor(clearance_m / emap.resolution_m))
    padded = np.pad(z, reach, mode="edge")
    ny, nx = z.shape
    out = z + np.float32(clearance_m)
    for di in range(-reach, reach + 1):
        for dj in range(-reach, reach + 1):
            r2 = (di * di + dj * dj) * emap.resolution_m**2
            if r2 > clearance_m**2 or (di == 0 and dj == 0):
                continue
            lift = np.float32(np.sqrt(clearance_m**2 - r2))
            shifted = padded[reach + di : reach + di + ny, reach + dj : reach + dj + nx]
            np.maximum(out, shifted + lift, out=out)
    return emap.with_elevations(out)


@dataclass(frozen=True, eq=False)
class ElevationLayers:
    """The pair of layers that bound the vehicle's altitude."""

    lower: ElevationMap
    """``Elevation_min``: the lowest the vehicle may fly."""
    upper: ElevationMap
    """``Elevation_max``: the highest the vehicle may fly."""

    @classmethod
    def build(
        cls,
        emap: ElevationMap,
        min_clearance_m: float = 5.0,
        max_clearance_m: float = 15.0,
        mode: ClearanceMode = "euclidean",
    ) -> ElevationLayers:
        if not min_clearance_m < max_clearance_m:
            raise TerrainError(
                f"min clearance ({min_clearance_m} m) must be below max clearance ({max_clearance_m} m)"
            )
        return cls(clearance_layer(emap, min_clearance_m, mode), clearance_layer(emap, max_clearance_m, mode))

    def middle(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray | float:
        """Halfway between the layers: where a start or goal given as X,Y is placed."""
        return 0.5 * (np.asarray(self.lower.elevation(x, y)) + np.asarray(self.upper.elevation(x, y)))

    def contains(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Whether each (x, y, z) is inside the map and between the layers."""
        inside = np.asarray(self.lower.contains(x, y))
        lo = np.asarray(self.lower.elevation(x, y))
        hi = np.asarray(self.upper.elevation(x, y))
        return inside & (np.asarray(z) >= lo) & (np.asarray(z) <= hi)
