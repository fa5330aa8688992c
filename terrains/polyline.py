"""Polylines: their length, arc length, climb, and dense resampling.

Every path noe measures is a polyline of (T, 3) points, whether the expert's 0.15 m samples or a
student's 10 m waypoints; these are the one place its length and its points at given arc lengths
are computed, so that every planner's path is measured alike. What is measured along a path is
measured on it :func:`densify`'d, so that it does not depend on how a planner spaced its waypoints.
"""

from __future__ import annotations

import numpy as np


def segment_lengths(points: np.ndarray) -> np.ndarray:
    """(T - 1,) length of each segment of the polyline through ``points`` (T, D)."""
    return np.linalg.norm(np.diff(points, axis=0), axis=1)


def polyline_length(points: np.ndarray) -> float:
    """Length of the polyline through ``points`` (T, D); 0 for fewer than two points."""
    return float(segment_lengths(points).sum())


def arc_length(points: np.ndarray, *, horizontal: bool = False) -> np.ndarray:
    """(T,) cumulative arc length at each point, 0 at the first; ``horizontal``: of the (x, y) track only."""
    steps = np.hypot(*np.diff(points[:, :2], axis=0).T) if horizontal else segment_lengths(points)
    return np.concatenate([[0.0], np.cumsum(steps)])


def climb_angles(points: np.ndarray) -> np.ndarray:
    """(T - 1,) flight-path angle of each segment of (T, 3) points, radians, nose up positive."""
    d = np.diff(np.asarray(points, dtype=np.float64), axis=0)
    return np.arctan2(d[:, 2], np.hypot(d[:, 0], d[:, 1]))


def points_at(points: np.ndarray, arc: np.ndarray, s: np.ndarray | float) -> np.ndarray:
    """The points at arc lengths ``s`` along the polyline whose cumulative arc length is ``arc``
    (:func:`arc_length`), linear between vertices and clamped to the ends: (..., D) for ``s`` (...)."""
    return np.stack([np.interp(s, arc, points[:, k]) for k in range(points.shape[1])], axis=-1)


def densify(positions: np.ndarray, max_step_m: float) -> np.ndarray:
    """Points along the polyline at most ``max_step_m`` apart, the original vertices included."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    if len(p) < 2:
        return p
    seg = np.diff(p, axis=0)
    n = np.maximum(1, np.ceil(np.linalg.norm(seg, axis=1) / max_step_m).astype(np.intp))
    start = np.repeat(np.arange(len(seg)), n)
    first = np.cumsum(n) - n  # index of each segment's first point
    t = (np.arange(len(start)) - first[start]) / n[start]  # 0, 1/k, ..., (k-1)/k in each segment
    return np.vstack([p[start] + seg[start] * t[:, None], p[-1:]])
