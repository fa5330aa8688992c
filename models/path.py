"""A planned path, the one answer every planner gives (expert, bc, ours), and its metrics.

Everything that produces or reports a path uses :class:`PlannedPath` and :func:`path_metrics`,
so the expert, the students, the evaluation and the server measure paths the same way.

Metrics are taken on a *dense* resampling of the polyline (at most ``DENSE_STEP_M`` apart, and at
most a quarter of the terrain's grid spacing), so they do not depend on how a planner spaced its
waypoints: the expert's 0.15 m samples and a student's 10 m waypoints are measured alike.
``mean_z_m`` and ``mean_agl_m`` are arc-length means (the mean over equally spaced points).

An infeasible answer may carry no positions; its metrics are then NaN, written as ``null`` in
JSON (strict JSON has no NaN). JSON waypoints are rounded to the micrometre: coarser rounding
would show up as curvature noise when a 0.15 m-spaced path is verified from its file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from terrains.elevation_map import ElevationMap
from terrains.errors import NoeError
from terrains.observers import Observer
from terrains.path_exposure import path_exposure
from terrains.polyline import densify, polyline_length

DENSE_STEP_M = 0.1
"""Largest spacing of the dense resampling used for metrics and clearance checks."""


@dataclass(frozen=True)
class Waypoint:
    """A start or goal as a user gives it: position, with altitude and yaw optional."""

    x: float
    """East, metres from the map's south-west corner."""
    y: float
    """North, metres from the map's south-west corner."""
    z: float | None = None
    """Absolute altitude in metres; ``None`` places it halfway between the elevation layers."""
    yaw: float | None = None
    """Heading in radians from +x, counter-clockwise; ``None`` faces the other end of the request."""

    def __post_init__(self) -> None:
        for name in ("x", "y", "z", "yaw"):
            value = getattr(self, name)
            if value is None and name in ("z", "yaw"):
                continue
            if not isinstance(value, (int, float, np.floating, np.integer)) or not math.isfinite(value):
                raise NoeError(f"waypoint {name} must be a finite number, got {value!r}")
            object.__setattr__(self, name, float(value))

    @classmethod
    def parse(cls, text: str) -> Waypoint:
        """``"X,Y"``, ``"X,Y,Z"`` or ``"X,Y,Z,YAW"`` as typed on the command line."""
        parts = [p.strip() for p in text.split(",")]
        if not 2 <= len(parts) <= 4:
            raise NoeError(f"a waypoint is X,Y[,Z[,YAW]], got {text!r}")
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise NoeError(f"a waypoint is X,Y[,Z[,YAW]] of numbers, got {text!r}") from None
        return cls(*values)


@dataclass(frozen=True)
class PathMetrics:
    """What the evaluation tables report about one path."""

    length_m: float
    """Arc length of the polyline through the positions."""
    mean_z_m: float
    """Arc-length mean of the absolute altitude."""
    mean_agl_m: float
    """Arc-length mean of the height above the terrain."""
    min_clearance_m: float
    """Smallest height above the terrain along the dense path; negative means it hits the terrain."""
    exposure_share: float | None = None
    """Share of the length at least one observer sees (:mod:`terrains.path_exposure`); None without observers."""
    mean_observers: float | None = None
    """Length-weighted mean number of observers that see the path; None without observers."""


def path_metrics(positions: np.ndarray, emap: ElevationMap, observers: tuple[Observer, ...] = ()) -> PathMetrics:
    """Length, mean altitude, mean height above ground, minimum clearance (and exposure) of a polyline."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    exposure = path_exposure(p, emap, observers) if observers else None
    seen = {} if exposure is None else {"exposure_share": exposure.share, "mean_observers": exposure.mean_observers}
    if len(p) == 0:
        nan = float("nan")
        return PathMetrics(0.0, nan, nan, nan, **seen)
    length = polyline_length(p)
    dense = densify(p, min(DENSE_STEP_M, 0.25 * emap.resolution_m))
    agl = dense[:, 2] - np.asarray(emap.elevation(dense[:, 0], dense[:, 1]))
    return PathMetrics(length, float(dense[:, 2].mean()), float(agl.mean()), float(agl.min()), **seen)


@dataclass
class PlannedPath:
    """One planner's answer to one start/goal request."""

    planner: str
    """Who planned it: ``"expert"``, ``"bc"``, ``"ours"``, or a baseline's name."""
    feasible: bool
    """Whether the path is a valid answer; if not, ``reason`` says why."""
    positions: np.ndarray
    """(T, 3) world positions, metres; may be (0, 3) when infeasible."""
    quaternions_wxyz: np.ndarray
    """(T, 4) body-to-world orientations, wxyz, one per position."""
    planning_time_s: float
    """Wall time the planner spent on this request."""
    reason: str = ""
    """Why it is infeasible, in plain words; empty when feasible."""
    extras: dict[str, Any] = field(default_factory=dict)
    """Planner-specific details (the expert's cost, a policy's chosen mode, ...)."""

    def __post_init__(self) -> None:
        self.positions = _rows(self.positions, 3, "positions")
        self.quaternions_wxyz = _rows(self.quaternions_wxyz, 4, "quaternions_wxyz")
        if len(self.positions) != len(self.quaternions_wxyz):
            raise NoeError(f"{len(self.positions)} positions but {len(self.quaternions_wxyz)} quaternions")

    @classmethod
    def infeasible(cls, planner: str, reason: str, planning_time_s: float = 0.0, **extras: Any) -> PlannedPath:
        """An answer with no path, saying why."""
        return cls(planner, False, np.zeros((0, 3)), np.zeros((0, 4)), planning_time_s, reason, dict(extras))

    def metrics(self, emap: ElevationMap, observers: tuple[Observer, ...] = ()) -> PathMetrics:
        return path_metrics(self.positions, emap, observers)

    def to_json(self, emap: ElevationMap, observers: tuple[Observer, ...] = (),
                metrics: PathMetrics | None = None) -> dict[str, Any]:
        """The ``path.json`` form of docs/CONVENTIONS.md (``reason`` added when infeasible, ``exposure`` with
        observers); ``metrics``: this path's :meth:`metrics` on ``emap`` with ``observers``, if already measured."""
        m = metrics or self.metrics(emap, observers)
        out: dict[str, Any] = {
            "planner": self.planner,
            "feasible": bool(self.feasible),
            "waypoints": np.round(self.positions, 6),
            "length_m": m.length_m,
            "mean_z_m": m.mean_z_m,
            "min_clearance_m": m.min_clearance_m,
            "planning_time_s": self.planning_time_s,
        }
        if not self.feasible:
            out["reason"] = self.reason
        if observers:
            out["exposure"] = {"share": m.exposure_share, "mean_observers": m.mean_observers}
        return json_safe(out)


def _rows(values: np.ndarray, width: int, name: str) -> np.ndarray:
    """``values`` as a (T, width) float array; an empty input is (0, width)."""
    a = np.asarray(values, dtype=np.float64)
    if a.size == 0:
        return a.reshape(0, width)
    if a.ndim != 2 or a.shape[1] != width:
        raise NoeError(f"{name} must have shape (T, {width}), got {a.shape}")
    return a


def json_safe(value: Any) -> Any:
    """Plain JSON types: numpy scalars and arrays unwrapped, NaN and infinities as ``None``."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "f" and np.isfinite(value).all():
            return value.tolist()  # plain floats already, without a walk over each
        return json_safe(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer, int)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    return value
