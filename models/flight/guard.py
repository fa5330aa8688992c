"""The guard around a learned plan: lift (or lower) it where it would fly too low, before it is flown.

Two layers, chosen per request (``Guard``), after the shape PEERS.md describes for gatekeeper and
FaSTrack: keep the fast planner, check its plan, repair it, or fall back.

- ``onboard`` — what a vehicle without a map can do, from the policy's own outputs: among the
  modes the policy predicts clear of its own predicted ground, fly the one with the lowest predicted
  collision cost (the policy's own rule otherwise); lift every waypoint, and every point between
  two waypoints, to at least ``clearance_m`` above the *predicted* terrain elevation. Between two
  waypoints the floor is the higher of their two predictions: the terrain between them is unknown.
- ``map`` — the server holds the map: keep every waypoint, and every 0.15 m sample of the flyable
  path between them, inside the expert's band ``[Elevation_min, Elevation_max]`` (``margin_m``
  inside it), as the expert itself flies.
- ``none`` — the policy's waypoints as they are.

Lifting keeps the Dubins airplane's climb limit: :func:`fit_profile` returns the smallest change of
the altitude profile that puts it above the floor (and, where possible, under the ceiling) with a
slope of at most ``tan(max_climb)`` against horizontal arc length, the start (and the end, when it is
the goal) pinned. The horizontal curve is untouched, so its turn radius is too.
"""

from __future__ import annotations

import math
import typing
from dataclasses import dataclass, fields
from typing import Literal

import numpy as np

from terrains.camera import CameraConfig, camera_rays
from terrains.layers import ElevationLayers

Guard = Literal["none", "onboard", "map"]
"""Which guard runs around a policy's plan."""
GUARDS: tuple[str, ...] = typing.get_args(Guard)

CHANGE_EPS_M = 0.01
"""A plan whose flown part moved by more than this anywhere counts as changed by the guard."""


@dataclass(frozen=True)
class Repairs:
    """What the guard and the flyable-path step changed, summed over the plans of one answer."""

    plans: int = 0
    """Plans the guard looked at."""
    plans_changed: int = 0
    """Plans whose flown part it moved by more than 1 cm somewhere."""
    waypoints_lifted: int = 0
    """Waypoints raised (onboard: to the floor over the predicted ground; map: into the band)."""
    waypoints_lowered: int = 0
    """Waypoints lowered under the band's top (map guard)."""
    modes_switched: int = 0
    """Plans where the onboard guard flew another mode than the policy's lowest-cost one."""
    waypoints_dropped: int = 0
    """Waypoints left out: bunched up, outside the map (map guard), or with no Owen curve to them."""
    flown_m: float = 0.0
    """Arc length flown that these repairs cover."""
    height_added_m2: float = 0.0
    """Integral of (flown z - the raw plan's z) over arc length; divide by ``flown_m`` for the mean."""
    max_height_added_m: float = 0.0
    """Largest lift at any point flown."""
    max_height_removed_m: float = 0.0
    """Largest drop at any point flown (map guard, above the band)."""

    def __add__(self, other: Repairs) -> Repairs:
        values = {}
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            values[f.name] = max(a, b) if f.name.startswith("max_") else a + b
        return Repairs(**values)

    @property
    def mean_height_added_m(self) -> float:
        """Arc-length mean of what the guard added to the altitude where it flew (negative: lowered)."""
        return self.height_added_m2 / self.flown_m if self.flown_m > 0 else 0.0


def choose_mode(modes: np.ndarray, costs: np.ndarray, predicted_ground: np.ndarray) -> int:
    """The onboard guard's mode: the lowest predicted cost among the modes predicted clear of the
    predicted ground at every waypoint, or the lowest cost of all when none is."""
    clear = (modes[..., 2] > predicted_ground).all(axis=1)  # (M,)
    candidates = np.flatnonzero(clear) if clear.any() else np.arange(len(costs))
    return int(candidates[np.argmin(costs[candidates])])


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


def band(layers: ElevationLayers, xy: np.ndarray, margin_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(floor, ceiling) of the map guard at points (N, 2): the layers, ``margin_m`` inside."""
    x, y = np.asarray(xy, dtype=np.float64).T
    lo = np.asarray(layers.lower.elevation(x, y), dtype=np.float64) + margin_m
    hi = np.asarray(layers.upper.elevation(x, y), dtype=np.float64) - margin_m
    return lo, np.maximum(hi, lo)


def guard_waypoints(z: np.ndarray, floor: np.ndarray, ceiling: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Waypoint altitudes clipped to [floor, ceiling] (floor wins); and how many were lifted, lowered."""
    guarded = np.maximum(np.minimum(z, ceiling), floor)
    return guarded, int((guarded > z + CHANGE_EPS_M).sum()), int((guarded < z - CHANGE_EPS_M).sum())


def _majorant(f: np.ndarray, s: np.ndarray, k: float) -> np.ndarray:
    """The smallest function >= f with slope at most k in s: max over s' of f(s') - k |s - s'|."""
    forward = np.maximum.accumulate(f + k * s) - k * s
    backward = np.maximum.accumulate((f - k * s)[::-1])[::-1] + k * s
    return np.maximum(forward, backward)


def fit_profile(s: np.ndarray, z: np.ndarray, floor: np.ndarray, ceiling: np.ndarray, slope: float, *,
                pin_end: bool = False) -> np.ndarray:
    """Altitudes along a curve, above ``floor`` and (where the slope allows) under ``ceiling``.

    ``s`` is horizontal arc length (non-decreasing), ``z`` the curve's altitude (itself within the
    slope), ``slope`` the largest |dz/ds| allowed. The start keeps its altitude (the vehicle is
    there); with ``pin_end`` the end does too (the goal). Where the floor rises faster than the
    vehicle can climb from a pinned end, the floor is given up there rather than the slope.
    First the profile is lowered under the ceiling (the largest slope-limited function under
    ``min(z, ceiling)``), then lifted over the floor (the smallest slope-limited function over it),
    so lifting wins where both cannot hold.
    """
    s = np.asarray(s, dtype=np.float64)
    floor = np.asarray(floor, dtype=np.float64)
    ceiling = np.asarray(ceiling, dtype=np.float64)
    reach_up = z[0] + slope * s
    reach_down = z[0] - slope * s
    if pin_end:
        reach_up = np.minimum(reach_up, z[-1] + slope * (s[-1] - s))
        reach_down = np.maximum(reach_down, z[-1] - slope * (s[-1] - s))
    floor = np.minimum(floor, reach_up)
    ceiling = np.maximum(ceiling, reach_down)
    lowered = -_majorant(-np.minimum(z, ceiling), s, slope)
    return _majorant(np.maximum(lowered, floor), s, slope)
