"""Independent verification of a path against the expert's constraints.

Independent of the planner on purpose: it shares no code with :mod:`models.expert.validity` (numpy
lookups on a dense resampling instead of the planner's scalar checks at its motion resolution)
and looks only at the positions, not at OMPL's states. The tests, the evaluation and every server
reply use it to check any planner's path: inside the map, clear of the terrain, between the layers,
within the Dubins airplane's turn radius, climb angle and descent angle (``ExpertConfig.descent_limit_rad``:
a vehicle profile may allow a steeper descent than climb, though the planner flies the smaller both ways).

Two verdicts, because the two questions differ:

- :attr:`PathVerification.safe` — what *feasible* means in every reply, for every planner: inside
  the map, above the terrain everywhere on the dense resampling, within the turn radius and climb
  limit. A path that does this can be flown without hitting anything.
- :attr:`PathVerification.ok` — the expert's own contract, stricter: also between the layers
  ``[Elevation_min, Elevation_max]`` everywhere. The band is a planning choice (how low the expert
  aims, what the map guard enforces on the policies), not a safety limit, so a policy path below
  5 m but above the terrain is feasible and says ``between_layers: false``.

Each violation is located: :attr:`PathVerification.failures` lists the first place of each kind
along the path (metres of arc length and x, y), so a reply can say "under the terrain 37.2 m along
the path, at (120.3, 455.1)".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrains.elevation_map import ElevationMap, elevations_at
from terrains.errors import NoeError
from terrains.layers import ElevationLayers
from terrains.polyline import arc_length, climb_angles, densify

from ..config import ExpertConfig

CHECK_STEP_M = 0.05
"""Spacing of the dense resampling the layer check runs on."""
CURVATURE_MIN_STEP_M = 0.01
"""Points closer than this to the previous one are skipped when reading curvature: the circle
through two nearly coincident points and a third is all rounding noise (a path's last, partial
step can be a fraction of a millimetre)."""
CURVATURE_TOLERANCE = 0.02
"""Relative slack on the turn-radius limit: finite differences of a sampled arc."""
CLIMB_TOLERANCE_RAD = 2e-3
"""Absolute slack on the climb-angle limit."""


@dataclass(frozen=True)
class Failure:
    """The first place along a path where one constraint breaks."""

    kind: str
    """What breaks: ``outside the map``, ``under the terrain``, ``outside the elevation layers``,
    ``turn too tight``, ``climb too steep`` or ``descent too steep``."""
    along_m: float
    """Arc length from the path's first point to where it first breaks, metres."""
    x: float
    """East of that place, metres."""
    y: float
    """North of that place, metres."""
    detail: str
    """How badly, in words (``by 1.60 m``, ``radius 2.10 m``)."""
    safety: bool
    """Whether it makes the path unsafe (everything but the elevation layers)."""

    def describe(self, offset_m: float = 0.0) -> str:
        """``kind``, where and how badly; ``offset_m`` is added to ``along_m`` (a stretch of a longer path)."""
        along = self.along_m + offset_m
        return f"{self.kind} {along:.1f} m along the path, at ({self.x:.1f}, {self.y:.1f}), {self.detail}".rstrip(", ")


@dataclass(frozen=True)
class PathVerification:
    """How one path measures against the layers and the vehicle limits."""

    between_layers: bool
    """Every dense sample is inside the map and between the lower and upper layer."""
    min_clearance_m: float
    """Smallest height above the terrain on the dense resampling."""
    min_layer_margin_m: float
    """Smallest distance (in z) to either layer; negative where the path leaves the band."""
    max_curvature_per_m: float
    """Largest horizontal curvature (1 / turn radius) between consecutive samples."""
    max_climb_rad: float
    """Largest flight-path angle upwards between consecutive samples (0 on a path that never climbs)."""
    max_descent_rad: float
    """Largest flight-path angle downwards, as a positive angle (0 on a path that never descends)."""
    curvature_limit_per_m: float
    """1 / minimum turn radius."""
    climb_limit_rad: float
    """Maximum flight-path angle upwards."""
    descent_limit_rad: float
    """Maximum flight-path angle downwards."""
    inside_map: bool = True
    """Every dense sample is inside the map."""
    failures: tuple[Failure, ...] = ()
    """The first place of each broken constraint, in order along the path."""

    @property
    def within_limits(self) -> bool:
        return (self.max_curvature_per_m <= self.curvature_limit_per_m * (1 + CURVATURE_TOLERANCE)
                and self.max_climb_rad <= self.climb_limit_rad + CLIMB_TOLERANCE_RAD
                and self.max_descent_rad <= self.descent_limit_rad + CLIMB_TOLERANCE_RAD)

    @property
    def ok(self) -> bool:
        """Between the layers and within the vehicle's limits (the expert's contract)."""
        return self.between_layers and self.within_limits

    @property
    def safe(self) -> bool:
        """Inside the map, above the terrain and within the vehicle's limits: *feasible* in a reply."""
        return self.inside_map and self.min_clearance_m > 0 and self.within_limits

    def describe(self) -> str:
        """One line saying what fails, for an infeasible answer's ``reason``."""
        problems = []
        if not self.between_layers:
            problems.append(f"leaves the elevation layers by {-self.min_layer_margin_m:.2f} m")
        if self.max_curvature_per_m > self.curvature_limit_per_m * (1 + CURVATURE_TOLERANCE):
            problems.append(f"turns at radius {1 / self.max_curvature_per_m:.2f} m")
        if self.max_climb_rad > self.climb_limit_rad + CLIMB_TOLERANCE_RAD:
            problems.append(f"climbs at {self.max_climb_rad:.3f} rad")
        if self.max_descent_rad > self.descent_limit_rad + CLIMB_TOLERANCE_RAD:
            problems.append(f"descends at {self.max_descent_rad:.3f} rad")
        return "; ".join(problems) or "within every constraint"

    def unsafe_reason(self, offset_m: float = 0.0) -> str:
        """The first safety failure along the path and where, the other kinds named; empty when safe.

        ``offset_m``: the path checked is a stretch starting this far along a longer one."""
        unsafe = [f for f in self.failures if f.safety]
        if not unsafe:
            return ""
        more = f" (then also: {', '.join(f.kind for f in unsafe[1:])})" if len(unsafe) > 1 else ""
        return unsafe[0].describe(offset_m) + more


def horizontal_curvature(positions: np.ndarray) -> np.ndarray:
    """Menger curvature of each consecutive triple of (x, y) points; 0 where points coincide."""
    p = np.asarray(positions, dtype=np.float64)[:, :2]
    if len(p) < 3:
        return np.zeros(0)
    a, b, c = p[:-2], p[1:-1], p[2:]
    ab, bc, ca = b - a, c - b, a - c
    cross = ab[:, 0] * bc[:, 1] - ab[:, 1] * bc[:, 0]
    denom = np.linalg.norm(ab, axis=1) * np.linalg.norm(bc, axis=1) * np.linalg.norm(ca, axis=1)
    out = np.zeros(len(a))
    ok = denom > 1e-12
    out[ok] = 2.0 * np.abs(cross[ok]) / denom[ok]
    return out


def thinned(positions: np.ndarray, min_step_m: float) -> np.ndarray:
    """The points at least ``min_step_m`` from the previously kept one; the last point always ends it.

    Where consecutive points are clearly that far apart (all but a path's last, partial step and
    points that coincide) every point is kept, a whole stretch at once; only around a closer step
    are the points compared one by one with the last kept."""
    p = np.asarray(positions, dtype=np.float64)
    close = np.flatnonzero(np.sqrt((np.diff(p, axis=0) ** 2).sum(axis=1)) < min_step_m * (1 + 1e-9))
    keep, last, i = [np.zeros(1, dtype=np.intp)], 0, 1
    while i < len(p):
        if last == i - 1:  # clear steps up to the next close one: all kept
            j = close[np.searchsorted(close, last)] if len(close) and close[-1] >= last else len(p) - 1
            if j > last:
                keep.append(np.arange(last + 1, j + 1))
                last = i = j
                i += 1
                continue
        if np.linalg.norm(p[i] - p[last]) >= min_step_m:
            keep.append(np.array([i]))
            last = i
        i += 1
    kept = np.concatenate(keep)
    kept[-1] = len(p) - 1
    return p[kept]


def verify_path(
    positions: np.ndarray,
    emap: ElevationMap,
    config: ExpertConfig | None = None,
    layers: ElevationLayers | None = None,
) -> PathVerification:
    """Check a path sampled finely (the expert's 0.15 m) against layers and vehicle limits.

    ``config`` (default: the paper's) gives the layers and limits; pass ``layers`` to reuse built ones.

    Curvature and climb are read from consecutive samples, so a coarse polyline (a student's
    10 m waypoints) shows its corners as tight turns; the layer check densifies first.
    """
    config = ExpertConfig() if config is None else config
    if layers is None:
        layers = ElevationLayers.build(emap, config.min_clearance_m, config.max_clearance_m, config.clearance_mode)
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        raise NoeError("cannot verify an empty path")
    dense = densify(p, min(CHECK_STEP_M, 0.25 * emap.resolution_m))
    x, y, z = dense.T
    inside = np.asarray(emap.contains(x, y))
    ground, lower, upper = elevations_at((emap, layers.lower, layers.upper), x, y)
    margin = np.where(inside, np.minimum(z - lower, upper - z), -np.inf)
    clearance = np.where(inside, z - ground, np.inf)
    return _with_limits(p, config, between_layers=bool((margin >= 0).all()),
                        min_clearance_m=float(clearance.min()) if inside.any() else float("-inf"),
                        min_layer_margin_m=float(margin.min()), inside_map=bool(inside.all()),
                        terrain_failures=_terrain_failures(dense, inside, clearance, margin))


def verify_joined(positions: np.ndarray, parts: list[tuple[np.ndarray, PathVerification]], emap: ElevationMap,
                  config: ExpertConfig, layers: ElevationLayers) -> PathVerification:
    """:func:`verify_path` of ``positions``, a path joined from consecutive ``parts`` (each part's
    positions and its check), without looking at the terrain under it again.

    Where each part starts exactly where the last ended and the path is the parts end to end, its
    dense resampling is theirs end to end (:func:`densify` works segment by segment), so its
    terrain, map and layer verdicts and minima are the parts' combined; the turns and climbs,
    which span the joins, are read on the whole. Parts that do not join so, or one that breaks a
    terrain constraint (whose place along the whole is then measured on it), get the whole checked.
    """
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    pieces = [parts[0][0]] + [part[1:] for part, _ in parts[1:]]
    joins = all(np.array_equal(a[-1], b[0]) for (a, _), (b, _) in zip(parts[:-1], parts[1:], strict=True))
    clear = all(c.inside_map and c.min_clearance_m > 0 and c.between_layers for _, c in parts)
    if not (joins and clear and np.array_equal(np.vstack(pieces), p)):
        return verify_path(p, emap, config, layers)
    if len(parts) == 1:
        return parts[0][1]
    return _with_limits(p, config, between_layers=True,
                        min_clearance_m=min(c.min_clearance_m for _, c in parts),
                        min_layer_margin_m=min(c.min_layer_margin_m for _, c in parts), inside_map=True,
                        terrain_failures=[])


def _with_limits(p: np.ndarray, config: ExpertConfig, *, between_layers: bool, min_clearance_m: float,
                 min_layer_margin_m: float, inside_map: bool, terrain_failures: list[Failure]) -> PathVerification:
    """The verification of ``p``: the terrain verdicts given, the turns and climbs measured on ``p``."""
    curvature, climb, descent, limit_failures = _limits(p, config)
    return PathVerification(
        between_layers=between_layers, min_clearance_m=min_clearance_m, min_layer_margin_m=min_layer_margin_m,
        max_curvature_per_m=curvature, max_climb_rad=climb, max_descent_rad=descent,
        curvature_limit_per_m=1.0 / config.turn_radius_m, climb_limit_rad=config.max_climb_rad,
        descent_limit_rad=config.descent_limit_rad, inside_map=inside_map,
        failures=_sorted(terrain_failures + limit_failures),
    )


def _limits(p: np.ndarray, config: ExpertConfig) -> tuple[float, float, float, list[Failure]]:
    """Largest curvature, climb and descent of a path's samples, and the first turn, climb and descent
    past the limits."""
    climb = climb_angles(p)
    corners = thinned(p, CURVATURE_MIN_STEP_M)
    curvature = horizontal_curvature(corners)
    found: list[Failure] = []
    tight = curvature > (1.0 / config.turn_radius_m) * (1 + CURVATURE_TOLERANCE)
    _first(found, corners, tight, "turn too tight", f"radius {1 / max(curvature.max(initial=0.0), 1e-12):.2f} m",
           True, slice(1, -1))
    steep = climb > config.max_climb_rad + CLIMB_TOLERANCE_RAD
    _first(found, p, steep, "climb too steep", f"{climb.max(initial=0.0):.3f} rad", True, slice(None, -1))
    steep = -climb > config.descent_limit_rad + CLIMB_TOLERANCE_RAD
    _first(found, p, steep, "descent too steep", f"{-climb.min(initial=0.0):.3f} rad", True, slice(None, -1))
    return (float(curvature.max(initial=0.0)), float(climb.max(initial=0.0)), float(-climb.min(initial=0.0)),
            found)


def _terrain_failures(dense: np.ndarray, inside: np.ndarray, clearance: np.ndarray,
                      margin: np.ndarray) -> list[Failure]:
    """The first dense point outside the map, under the terrain and outside the layers, each if any."""
    found: list[Failure] = []
    _first(found, dense, ~inside, "outside the map", "", True, slice(None))
    _first(found, dense, clearance <= 0, "under the terrain", f"by {-clearance.min():.2f} m", True, slice(None))
    _first(found, dense, margin < 0, "outside the elevation layers", f"by {-margin.min():.2f} m", False, slice(None))
    return found


def _first(found: list[Failure], points: np.ndarray, bad: np.ndarray, kind: str, detail: str, safety: bool,
           part: slice) -> None:
    """Add where ``bad`` (over ``points[part]``) first holds, along ``points``' arc length (measured only then)."""
    if bad.any():
        i = int(np.argmax(bad))
        along, at = arc_length(points)[part], points[part]
        found.append(Failure(kind, float(along[i]), float(at[i, 0]), float(at[i, 1]), detail, safety))


def _sorted(failures: list[Failure]) -> tuple[Failure, ...]:
    """In order along the path (the terrain's before the limits' at one place)."""
    return tuple(sorted(failures, key=lambda f: f.along_m))
