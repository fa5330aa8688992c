"""The onboard guard's knowledge of the ground: the terrain as the policy has predicted it on one flight."""

from __future__ import annotations

import math

import numpy as np

from terrains.camera import CameraConfig, camera_rays


class PredictedTerrain:
    """The terrain as the policy has predicted it so far on one flight: the highest predicted
    surface point in each cell of a horizontal grid, fused over every plan of the flight.

    This is the onboard guard's only knowledge of the ground, built from the policy's own outputs
    (no map): the surface points its predicted forward depth shows, and its predicted elevation
    under each waypoint. Why both, and why fused:

    - the elevation head predicts ``Elevation - z_vehicle``, and below the altitudes it was trained
      at (the expert's 5-15 m) its prediction follows the vehicle down (measured on the shipped
      ``ours``: 6 m too low on average at 2 m above the terrain, 0 m at 10 m), so a guard trusting
      it alone is led into the ground plan by plan. Depth is read from the images and drifts far
      less with altitude (1.3 m too low at 2 m above the terrain);
    - keeping the highest prediction of each cell over all plans keeps what was seen from higher up,
      and the highest of several noisy predictions errs on the safe side.

    The grid spans the extent it is built for (the map's, as a vehicle would know its operating
    area); points outside it are not kept.
    """

    def __init__(self, size_m: tuple[float, float], cell_m: float = 2.0) -> None:
        self.cell_m = float(cell_m)
        """Cell size, metres."""
        shape = (int(math.ceil(size_m[1] / cell_m)) + 1, int(math.ceil(size_m[0] / cell_m)) + 1)
        self.heights = np.full(shape, -np.inf)
        """(ny, nx) highest predicted surface z per cell (cell [i, j] covers y in [i, i+1) cells,
        x in [j, j+1)); ``-inf`` where nothing was predicted."""

    def add_points(self, xyz: np.ndarray) -> None:
        """Predicted surface points (N, 3)."""
        xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        i, j, ok = self._cells(xyz[:, :2])
        np.maximum.at(self.heights, (i[ok], j[ok]), xyz[ok, 2])

    def add_depth(self, depth_m: np.ndarray, position: np.ndarray, yaw: float, fov_deg: float, *,
                  max_range_m: float = 150.0) -> None:
        """Back-project a forward planar depth image (H, W) taken at ``position`` facing ``yaw``,
        roll = pitch = 0 (how the policy's cameras are posed); pixels farther than ``max_range_m``
        (sky, the far clip) are left out."""
        h, w = depth_m.shape
        rays = camera_rays(CameraConfig(width=w, height=h, fov_deg=fov_deg))[0]  # (H, W, 3) body frame
        depth = np.asarray(depth_m, dtype=np.float64)
        seen = depth <= max_range_m
        along = rays[seen] * (depth[seen] / rays[seen][:, 0])[:, None]  # planar depth: forward = depth
        forward, left, up = along[:, 0], along[:, 1], along[:, 2]
        c, s = math.cos(yaw), math.sin(yaw)
        self.add_points(np.column_stack([position[0] + c * forward - s * left,
                                         position[1] + s * forward + c * left, position[2] + up]))

    def ground(self, xy: np.ndarray) -> np.ndarray:
        """(N,) highest prediction within one cell of each point (N, 2); ``-inf`` where none."""
        i, j, _ = self._cells(xy)
        padded = np.pad(self.heights, 1, constant_values=-np.inf)
        ny, nx = padded.shape
        out = np.full(len(i), -np.inf)
        for di in (0, 1, 2):
            for dj in (0, 1, 2):
                ii, jj = i + di, j + dj
                ok = (ii >= 0) & (ii < ny) & (jj >= 0) & (jj < nx)
                out[ok] = np.maximum(out[ok], padded[ii[ok], jj[ok]])
        return out

    def _cells(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        i = np.floor(xy[:, 1] / self.cell_m).astype(int)
        j = np.floor(xy[:, 0] / self.cell_m).astype(int)
        ok = (i >= 0) & (i < self.heights.shape[0]) & (j >= 0) & (j < self.heights.shape[1])
        return i, j, ok
