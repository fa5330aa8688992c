"""Evaluation metrics (paper Section 4.6): what Table 1 measures of one planner's answer to one pair.

Choices the paper leaves open (also in docs/method.md):

- *Average path elevation* is the arc-length mean of the planned z (``models.path.path_metrics``),
  absolute as in the paper; the mean height above terrain is reported beside it because absolute z
  moves with the terrain's datum.
- *Collision-free* means a planned path whose smallest height above the terrain along a dense
  resampling is positive.
- *Dynamic feasibility* (the paper's stated limitation): the share of segments that climb or descend
  steeper than the Dubins airplane's max flight-path angle, or start a turn tighter than its minimum
  radius (the circle through a vertex and its two neighbours, in the horizontal plane).
- *Depth* over the pixels that see terrain (ground truth nearer than the far clip; sky pixels at the
  1000 m clip would turn a 1 % log error into 10 m and swamp the terrain), prediction
  ``exp(log_depth_scale * predicted)`` clipped to the far plane: the mean absolute error in metres (the paper's
  figure) and the standard monocular-depth metrics, AbsRel = mean(|pred - true| / true) and
  delta < 1.25 = share of pixels with max(pred / true, true / pred) < 1.25.
- *End to goal* is the horizontal distance from the path's last point to the goal: a plan is one
  shot of N_T waypoints, so this says whether it gets there (z is left out: the goal sits mid-band,
  and how low a planner arrives is what the elevation columns measure). *Length over straight* is
  the path length over the horizontal start-goal distance: a path that stops short is below 1.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from terrains.elevation_map import ElevationMap
from terrains.errors import NoeError
from terrains.observers import Observer
from terrains.polyline import climb_angles, segment_lengths

from ..config import ExpertConfig
from ..path import PathMetrics, PlannedPath, path_metrics
from ..policy.processing import depth_from_log


@dataclass(frozen=True)
class EvaluationPair:
    """One start/goal request of the evaluation, the same for every planner."""

    index: int
    """Position in the seeded sequence."""
    start: np.ndarray
    """(3,) world start, z at the middle of the elevation layers."""
    goal: np.ndarray
    """(3,) world goal, z at the middle of the elevation layers."""
    observers: tuple[Observer, ...] = ()
    """Who watches this pair: every planner's exposure is measured against them."""

    @property
    def distance_m(self) -> float:
        """Horizontal start-goal distance."""
        return float(np.hypot(*(self.goal[:2] - self.start[:2])))


@dataclass(frozen=True)
class PairResult:
    """One planner's answer to one pair, with the metrics Table 1 averages."""

    planner: str
    """Planner name (``expert`` or a policy's name)."""
    pair: EvaluationPair
    """The request."""
    path: PlannedPath
    """The answer."""
    metrics: PathMetrics
    """Length, mean z, mean height above ground, minimum clearance, exposure to the pair's observers."""
    collision_free: bool
    """A path, never below the terrain on the dense check."""
    dynamic_infeasible_share: float
    """Share of segments beyond the Dubins airplane's limits (NaN without a path)."""
    inference_ms: float
    """Policy forward pass, or the expert's planning time."""
    depth: DepthMetrics | None = None
    """Depth predicted at the start against the rendered one, terrain pixels (policies only)."""
    depth_images: tuple[np.ndarray, np.ndarray] | None = None
    """(true depth in metres, predicted scaled log depth), each (H, W), at the start (policies only)."""
    extras: dict = field(default_factory=dict)
    """Mode-specific details (closed loop: the guard, plans made, goal reached, what the guard changed)."""

    @property
    def end_to_goal_m(self) -> float:
        """Horizontal distance from the path's last point to the goal (NaN without a path)."""
        p = self.path.positions
        return float(np.hypot(*(p[-1, :2] - self.pair.goal[:2]))) if len(p) else float("nan")

    @property
    def length_over_straight(self) -> float:
        """Path length over the horizontal start-goal distance (NaN without a path)."""
        return self.metrics.length_m / self.pair.distance_m if len(self.path.positions) >= 2 else float("nan")


@dataclass(frozen=True)
class DepthMetrics:
    """Predicted against true depth over the pixels that see terrain."""

    error_m: float
    """Mean absolute error in metres (the paper's "average depth prediction error")."""
    abs_rel: float
    """Mean absolute relative error, |pred - true| / true."""
    delta_1_25: float
    """Share of pixels whose ratio max(pred / true, true / pred) is under 1.25."""


def is_collision_free(positions: np.ndarray, emap: ElevationMap) -> bool:
    """Whether a path exists and stays above the terrain everywhere along its dense resampling."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    return len(p) >= 2 and path_metrics(p, emap).min_clearance_m > 0.0


def dynamic_infeasible_share(positions: np.ndarray, turn_radius_m: float, max_climb_rad: float,
                             max_descent_rad: float | None = None) -> float:
    """Share of segments climbing steeper than ``max_climb_rad``, descending steeper than
    ``max_descent_rad`` (None: the climb limit) or turning tighter than ``turn_radius_m``.

    Segment i runs from vertex i to i + 1; its turn is the horizontal circle through vertices
    i - 1, i, i + 1 (the first segment has none). A relative tolerance of 1e-6 keeps arcs flown
    exactly at a limit (the expert's) feasible. Repeated points are dropped first.
    """
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    if len(p) >= 2:
        keep = np.concatenate([[True], segment_lengths(p) > 1e-9])
        p = p[keep]
    if len(p) < 2:
        return float("nan")
    climb = climb_angles(p)
    descent_limit = max_climb_rad if max_descent_rad is None else max_descent_rad
    bad = (climb > max_climb_rad * (1 + 1e-6)) | (-climb > descent_limit * (1 + 1e-6))
    if len(p) >= 3:
        bad[1:] |= turn_radius(p[:-2, :2], p[1:-1, :2], p[2:, :2]) < turn_radius_m * (1 - 1e-6)
    return float(bad.mean())


def turn_radius(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Radius of the circle through 2D points a, b, c (each (N, 2)); infinite when collinear."""
    ab = np.linalg.norm(b - a, axis=1)
    bc = np.linalg.norm(c - b, axis=1)
    ca = np.linalg.norm(a - c, axis=1)
    cross = np.abs((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        r = ab * bc * ca / (2.0 * cross)
    # A reversal (c back onto a, zero area) is the tightest turn of all, not a straight line.
    reversal = (cross <= 1e-12 * np.maximum(ab * bc, 1e-300)) & (ca < np.maximum(ab, bc))
    return np.where(reversal, 0.0, np.where(cross > 0, r, np.inf))


def depth_metrics(predicted_log_depth: np.ndarray, depth_m: np.ndarray, *, log_depth_scale: float,
                  max_depth_m: float) -> DepthMetrics:
    """Depth metrics over the pixels whose true depth is nearer than the far clip (NaN if none is).

    ``predicted_log_depth`` is the network's output, ``log(depth) / log_depth_scale`` (H, W); the
    prediction is clipped to the far plane, as the renderer clips the truth.
    """
    pred = depth_from_log(np.asarray(predicted_log_depth, dtype=np.float64), log_depth_scale)
    truth = np.asarray(depth_m, dtype=np.float64)
    if pred.shape != truth.shape:
        raise NoeError(f"predicted depth {pred.shape} and ground truth {truth.shape} differ in shape")
    terrain = truth < max_depth_m * (1 - 1e-6)
    if not terrain.any():
        nan = float("nan")
        return DepthMetrics(nan, nan, nan)
    p, t = np.minimum(pred, max_depth_m)[terrain], truth[terrain]
    error = np.abs(p - t)
    return DepthMetrics(float(error.mean()), float((error / t).mean()),
                        float((np.maximum(p / t, t / p) < 1.25).mean()))


def result_for(planner: str, pair: EvaluationPair, path: PlannedPath, emap: ElevationMap,
               expert: ExpertConfig, inference_ms: float, depth: DepthMetrics | None = None,
               depth_images: tuple[np.ndarray, np.ndarray] | None = None, **extras: object) -> PairResult:
    """Measure one answer; a path that was flown is measured even when it stopped short of the goal."""
    has_path = len(path.positions) >= 2
    return PairResult(
        planner=planner,
        pair=pair,
        path=path,
        metrics=path.metrics(emap, pair.observers),
        collision_free=has_path and is_collision_free(path.positions, emap),
        dynamic_infeasible_share=(dynamic_infeasible_share(path.positions, expert.turn_radius_m,
                                                           expert.max_climb_rad, expert.descent_limit_rad)
                                  if has_path else float("nan")),
        inference_ms=inference_ms,
        depth=depth,
        depth_images=depth_images,
        extras=dict(extras),
    )
