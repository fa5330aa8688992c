"""Path exposure: how much of a path the observers see — what nap-of-the-earth flight exists to keep low.

A path's *exposure* is the share of its length that at least one observer sees, and its *mean
observers* the length-weighted mean number of observers that see it. Both are measured on the
path resampled every :data:`EXPOSURE_STEP_M` with the exact sight lines of
:mod:`terrains.line_of_sight` (each stretch between two samples counts by the mean of its ends),
so every planner's path is measured alike whatever its waypoint spacing. A sample off the map is
looked at over the map's edge (clamped, as :meth:`terrains.ElevationMap.elevation` clamps).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .elevation_map import ElevationMap
from .line_of_sight import seen_by
from .observers import Observer, eye_positions
from .polyline import densify, segment_lengths

EXPOSURE_STEP_M = 0.5
"""Spacing of the samples exposure is measured on: half the default grid's cell."""


@dataclass(frozen=True)
class Exposure:
    """What the observers see of one path."""

    share: float
    """Share of the path's length seen by at least one observer, 0..1 (NaN without a path)."""
    mean_observers: float
    """Length-weighted mean number of observers that see the path (NaN without a path)."""
    points: np.ndarray
    """(M, 3) the samples along the path."""
    seen: np.ndarray
    """(M, K) bool: which observer sees which sample."""
    weights: np.ndarray
    """(M,) metres of path each sample stands for (half of each segment beside it)."""

    @property
    def exposed(self) -> np.ndarray:
        """(M,) bool: the samples at least one observer sees."""
        return np.asarray(self.seen.any(axis=1))


def path_exposure(positions: np.ndarray, emap: ElevationMap, observers: Sequence[Observer],
                  step_m: float = EXPOSURE_STEP_M) -> Exposure:
    """The exposure of the polyline through ``positions`` (T, 3) to ``observers``."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    points = densify(p, step_m)
    sx, sy = emap.size_m
    inside = np.column_stack([np.clip(points[:, 0], 0, sx), np.clip(points[:, 1], 0, sy), points[:, 2]])
    ranges = np.array([np.inf if o.range_m is None else o.range_m for o in observers])
    seen = seen_by(emap, eye_positions(emap, observers), inside, ranges)
    lengths = segment_lengths(points)
    weights = np.zeros(len(points))
    weights[:-1] += 0.5 * lengths
    weights[1:] += 0.5 * lengths
    total = float(lengths.sum())
    if total <= 0:
        return Exposure(float("nan"), float("nan"), points, seen, weights)
    share = min(1.0, float(weights @ seen.any(axis=1)) / total)
    mean_observers = min(float(seen.shape[1]), float(weights @ seen.sum(axis=1)) / total)
    return Exposure(share, mean_observers, points, seen, weights)
