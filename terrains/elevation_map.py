"""The elevation map: the paper's ``Elevation_T(x, y)`` on a regular grid.

Conventions (docs/CONVENTIONS.md, "Frames and units"): metres, x east, y north, z up, the origin at the
south-west corner of the map. The grid is *node-registered*: ``elevations[i, j]`` is the
terrain height at ``x = j * resolution_m``, ``y = i * resolution_m``; row 0 is the southern
edge. A map of ``(ny, nx)`` nodes therefore spans ``(nx - 1) * resolution_m`` metres east.

Lookups are bilinear and vectorised over numpy arrays; points outside the map are clamped to
the border (callers that must reject them use :meth:`ElevationMap.contains`). The torch
counterpart for the training losses is :func:`terrains.torch_lookup.elevation_torch`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from .errors import NoeError

if TYPE_CHECKING:
    from .geo import GeoReference

MAX_CELLS = 50_000_000
"""Largest grid we accept: a 100-million-cell map is a typo, not a terrain."""


class TerrainError(NoeError):
    """Bad terrain input (a grid, a file, a size)."""


@dataclass(frozen=True, eq=False)
class ElevationMap:
    """Terrain heights on a regular, node-registered grid."""

    elevations: np.ndarray
    """(ny, nx) float32 heights in metres; row 0 is the southern edge (y = 0)."""
    resolution_m: float
    """Grid spacing in metres, the same along x and y."""
    geo: GeoReference | None = None
    """Where the map lies on the Earth (:mod:`terrains.geo`); None for a map in a local frame only."""

    def __post_init__(self) -> None:
        z = np.ascontiguousarray(self.elevations, dtype=np.float32)
        if z.ndim != 2 or min(z.shape) < 2:
            raise TerrainError(f"elevations must be a 2D grid of at least 2x2 nodes, got shape {z.shape}")
        if z.size > MAX_CELLS:
            raise TerrainError(f"grid of {z.shape[0]}x{z.shape[1]} cells exceeds the limit of {MAX_CELLS:,}")
        if not np.isfinite(z).all():
            raise TerrainError("elevations contain NaN or infinite values")
        if not (np.isfinite(self.resolution_m) and self.resolution_m > 0):
            raise TerrainError(f"resolution_m must be a positive number, got {self.resolution_m}")
        if self.geo is not None:
            from .geo import GeoReference

            if not isinstance(self.geo, GeoReference):
                raise TerrainError(f"geo must be a GeoReference or None, got {type(self.geo).__name__}")
        z.setflags(write=False)
        object.__setattr__(self, "elevations", z)
        object.__setattr__(self, "resolution_m", float(self.resolution_m))

    # -- geometry -------------------------------------------------------------------------

    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx) node counts."""
        ny, nx = self.elevations.shape
        return int(ny), int(nx)

    @property
    def size_m(self) -> tuple[float, float]:
        """Extent (east, north) in metres."""
        ny, nx = self.shape
        return ((nx - 1) * self.resolution_m, (ny - 1) * self.resolution_m)

    @cached_property
    def z_min(self) -> float:
        return float(self.elevations.min())

    @cached_property
    def z_max(self) -> float:
        return float(self.elevations.max())

    @cached_property
    def z_mean(self) -> float:
        return float(self.elevations.mean(dtype=np.float64))

    def contains(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray | bool:
        """Whether (x, y) lies inside the map (borders included); NaN is outside."""
        sx, sy = self.size_m
        x, y = np.asarray(x), np.asarray(y)
        inside = (x >= 0.0) & (x <= sx) & (y >= 0.0) & (y <= sy)
        return bool(inside) if inside.ndim == 0 else inside

    def grid_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """Node coordinates: 1D arrays x (nx,) and y (ny,) in metres."""
        ny, nx = self.shape
        return np.arange(nx) * self.resolution_m, np.arange(ny) * self.resolution_m

    # -- lookups ----------------------------------------------------------------------------

    def elevation(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray | float:
        """Bilinear ``Elevation_T(x, y)``; vectorised, clamped to the map's border."""
        return bilinear(self.elevations, self.resolution_m, x, y)

    @cached_property
    def gradient(self) -> tuple[np.ndarray, np.ndarray]:
        """(dz/dx, dz/dy) at the nodes, each (ny, nx), by central differences."""
        dzdy, dzdx = np.gradient(self.elevations.astype(np.float64), self.resolution_m)
        return np.asarray(dzdx, dtype=np.float32), np.asarray(dzdy, dtype=np.float32)

    @cached_property
    def slope_rad(self) -> np.ndarray:
        """Terrain slope angle at the nodes, (ny, nx) radians."""
        gx, gy = self.gradient
        return np.arctan(np.hypot(gx, gy)).astype(np.float32)

    def with_elevations(self, elevations: np.ndarray) -> ElevationMap:
        """A map on the same grid and place with other heights (a clearance layer)."""
        return ElevationMap(elevations, self.resolution_m, self.geo)


def bilinear(grid: np.ndarray, resolution_m: float, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray | float:
    """Bilinear interpolation of a node-registered ``grid`` at metric (x, y), clamped.

    Free of Python loops and working in place on a few temporaries: a million points take about
    30 ms on one core (memory traffic, not arithmetic, is the cost).
    """
    return bilinear_grids((grid,), resolution_m, x, y)[0]


def elevations_at(maps: tuple[ElevationMap, ...], x: np.ndarray | float,
                  y: np.ndarray | float) -> list[np.ndarray | float]:
    """Each map's :meth:`ElevationMap.elevation` at the same points; maps on one grid (a terrain and
    its clearance layers) share the cell and weights of each point, found once."""
    first = maps[0]
    if all(m.shape == first.shape and m.resolution_m == first.resolution_m for m in maps):
        return bilinear_grids(tuple(m.elevations for m in maps), first.resolution_m, x, y)
    return [m.elevation(x, y) for m in maps]


def bilinear_grids(grids: tuple[np.ndarray, ...], resolution_m: float, x: np.ndarray | float,
                   y: np.ndarray | float) -> list[np.ndarray | float]:
    """:func:`bilinear` of several grids of one shape at the same points, each exactly as alone."""
    scalar = np.ndim(x) == 0 and np.ndim(y) == 0
    if scalar and math.isfinite(x) and math.isfinite(y):
        return _bilinear_point(grids, resolution_m, float(x), float(y))
    xb, yb = np.broadcast_arrays(np.atleast_1d(np.asarray(x, dtype=np.float64)), np.asarray(y, dtype=np.float64))
    ny, nx = grids[0].shape
    u = np.divide(xb, resolution_m)
    np.clip(u, 0.0, nx - 1, out=u)
    v = np.divide(yb, resolution_m)
    np.clip(v, 0.0, ny - 1, out=v)
    j0 = u.astype(np.intp)
    np.minimum(j0, nx - 2, out=j0)
    i0 = v.astype(np.intp)
    np.minimum(i0, ny - 2, out=i0)
    u -= j0  # fractional parts
    v -= i0
    k = i0
    k *= nx
    k += j0  # flat index of the south-west node of each cell
    k_e, k_n = k + 1, k + nx
    k_ne = k_n + 1
    out: list[np.ndarray | float] = []
    for grid in grids:
        flat = grid.reshape(-1)
        south = flat.take(k)
        south_e = flat.take(k_e)
        north = flat.take(k_n)
        north_e = flat.take(k_ne)
        south_e -= south
        z_s = south_e * u
        z_s += south
        north_e -= north
        z_n = north_e * u
        z_n += north
        z_n -= z_s
        z_n *= v
        z_n += z_s
        out.append(float(z_n[0]) if scalar else z_n)
    return out


def _bilinear_point(grids: tuple[np.ndarray, ...], resolution_m: float, x: float, y: float) -> list[float | np.ndarray]:
    """:func:`bilinear_grids` at one point, in Python floats: the same operations in the same
    precisions (the grid's float32 differences, float64 after), without numpy's per-call cost."""
    ny, nx = grids[0].shape
    u = min(max(x / resolution_m, 0.0), nx - 1.0)
    v = min(max(y / resolution_m, 0.0), ny - 1.0)
    j0, i0 = min(int(u), nx - 2), min(int(v), ny - 2)
    u, v = u - j0, v - i0
    k = i0 * nx + j0
    out: list[float | np.ndarray] = []
    for grid in grids:
        flat = grid.reshape(-1)
        south, south_e, north, north_e = flat[k], flat[k + 1], flat[k + nx], flat[k + nx + 1]
        z_s = float(south_e - south) * u + float(south)
        z_n = float(north_e - north) * u + float(north)
        out.append((z_n - z_s) * v + z_s)
    return out

