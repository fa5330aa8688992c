"""The onboard guard's knowledge of the ground: the terrain as the policy has predicted it on one flight."""

from __future__ import annotations

import math

import numpy as np

from terrains.camera import CameraConfig, camera_rays

from .calibration import ErrorModel, OnboardCalibration, shipped_calibration

MAX_RANGE_M = 150.0
"""Predicted depth farther than this is left out: sky and the far clip."""


class PredictedTerrain:
    """The terrain as the policy has predicted it so far on one flight: in each cell of a
    horizontal grid, an estimate of the elevation and its standard deviation, fused over every
    plan of the flight.

    This is the onboard guard's only knowledge of the ground, built from the policy's own outputs
    (no map): the surface points its predicted forward depth shows, and its predicted elevation
    under each waypoint. Each view of a cell is one measurement, corrected by the source's measured
    bias at its range and weighted by the inverse of its measured variance there
    (:class:`~models.flight.calibration.OnboardCalibration`): a per-cell Kalman update of a static
    elevation, so a near view outweighs a far one and the estimate does not creep up with the number
    of views as the highest prediction does. The pixels of one view in one cell share their error
    (one network output), so they make one measurement, not many.

    Why both sources: below the altitudes it was trained at, the elevation head's prediction
    follows the vehicle down (it predicts ``Elevation - z_vehicle``), while the depth is read from
    the images; far ahead, the elevation head is the better of the two.

    The grid spans the extent it is built for (the map's, as a vehicle would know its operating
    area); points outside it are not kept.
    """

    def __init__(self, size_m: tuple[float, float], cell_m: float = 2.0,
                 calibration: OnboardCalibration | None = None) -> None:
        self.cell_m = float(cell_m)
        """Cell size, metres."""
        self.calibration = calibration or shipped_calibration()
        """The error model of the predictions."""
        self.shape = (int(math.ceil(size_m[1] / cell_m)) + 1, int(math.ceil(size_m[0] / cell_m)) + 1)
        """(ny, nx) cells; cell [i, j] covers y in [i, i+1) cells, x in [j, j+1)."""
        n = self.shape[0] * self.shape[1]
        self._info = np.zeros(n)  # sum of 1 / variance over the views of a cell: 0 where none
        self._info_z = np.zeros(n)  # sum of z / variance

    # -- measurements -----------------------------------------------------------------------

    def add_points(self, xyz: np.ndarray, range_m: np.ndarray, source: ErrorModel) -> None:
        """Predicted surface points (N, 3) of one view, seen from ``range_m`` (N,) away, by ``source``:
        one measurement per cell they fall in, their bias-corrected mean elevation."""
        xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        cell, ok = self._cells(xyz[:, :2])
        if not ok.any():
            return
        bias, _ = source.at(range_m[ok])
        cells, index = np.unique(cell[ok], return_inverse=True)
        count = np.bincount(index)
        z = np.bincount(index, xyz[ok, 2] - bias) / count
        _, sigma = source.at(np.bincount(index, range_m[ok]) / count)
        w = 1.0 / sigma**2
        self._info[cells] += w
        self._info_z[cells] += w * z

    def add_depth(self, depth_m: np.ndarray, position: np.ndarray, yaw: float, fov_deg: float) -> None:
        """The policy's predicted forward depth (H, W) of a plan made at ``position`` facing ``yaw``
        (:func:`depth_points`)."""
        self.add_points(*depth_points(depth_m, position, yaw, fov_deg), self.calibration.depth)

    def add_elevations(self, xy: np.ndarray, elevation: np.ndarray, position: np.ndarray) -> None:
        """The elevation head's predictions ``elevation`` (...) under the points ``xy`` (..., 2) of
        one plan made at ``position``."""
        self.add_points(*elevation_points(xy, elevation, position), self.calibration.elevation)

    # -- what is known ----------------------------------------------------------------------

    def upper(self, xy: np.ndarray, k_sigma: float) -> np.ndarray:
        """(N,) the highest fused estimate plus ``k_sigma`` of its standard deviations within one
        cell of each point (N, 2); ``-inf`` where nothing was predicted. The neighbours stand for
        what is not known of where a prediction lies: a point of a slope seen a cell off."""
        cell, on = self._cells(xy)
        i, j = np.divmod(cell, self.shape[1])
        ny, nx = self.shape
        out = np.full(len(cell), -np.inf)
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                ii, jj = i + di, j + dj
                near = on & (ii >= 0) & (ii < ny) & (jj >= 0) & (jj < nx)
                c = ii[near] * nx + jj[near]
                info = self._info[c]
                known = info > 0
                ground = np.full(len(c), -np.inf)
                ground[known] = (self._info_z[c][known] + k_sigma * np.sqrt(info[known])) / info[known]
                out[near] = np.maximum(out[near], ground)
        return out

    def _cells(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flat cell index of each point (N, 2), and whether it is on the grid."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        i = np.floor(xy[:, 1] / self.cell_m).astype(np.int64)
        j = np.floor(xy[:, 0] / self.cell_m).astype(np.int64)
        ok = (i >= 0) & (i < self.shape[0]) & (j >= 0) & (j < self.shape[1])
        return np.where(ok, i * self.shape[1] + j, -1), ok


def depth_points(depth_m: np.ndarray, position: np.ndarray, yaw: float, fov_deg: float, *,
                 max_range_m: float = MAX_RANGE_M) -> tuple[np.ndarray, np.ndarray]:
    """A forward planar depth image (H, W) taken at ``position`` facing ``yaw``, roll = pitch = 0
    (how the policy's cameras are posed), back-projected: the surface points (N, 3) and their
    horizontal ranges (N,). Pixels farther than ``max_range_m`` (sky, the far clip) are left out."""
    h, w = depth_m.shape
    rays = camera_rays(CameraConfig(width=w, height=h, fov_deg=fov_deg))[0]  # (H, W, 3) body frame
    depth = np.asarray(depth_m, dtype=np.float64)
    seen = depth <= max_range_m
    along = rays[seen] * (depth[seen] / rays[seen][:, 0])[:, None]  # planar depth: forward = depth
    forward, left, up = along[:, 0], along[:, 1], along[:, 2]
    c, s = math.cos(yaw), math.sin(yaw)
    points = np.column_stack([position[0] + c * forward - s * left, position[1] + s * forward + c * left,
                              position[2] + up])
    return points, np.hypot(forward, left)


def elevation_points(xy: np.ndarray, elevation: np.ndarray, position: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Predicted elevations (...) under points ``xy`` (..., 2) of a plan made at ``position``: the
    points (N, 3) and their horizontal ranges (N,)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    points = np.column_stack([xy, np.asarray(elevation, dtype=np.float64).reshape(-1)])
    return points, np.hypot(xy[:, 0] - position[0], xy[:, 1] - position[1])
