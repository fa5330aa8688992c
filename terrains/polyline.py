"""Polylines resampled densely, so that what is measured along a path does not depend on how a
planner spaced its waypoints (the expert's 0.15 m samples and a student's 10 m waypoints alike)."""

from __future__ import annotations

import numpy as np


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
