"""The guard around a learned plan: lift (or lower) it where it would fly too low, before it is flown.

Three strategies, chosen per request by name (:data:`GuardName`, :func:`make_guard`), each owning
its mode choice, its floor and ceiling, and whether it repairs the plan at all. The shape is that
of gatekeeper (Agrawal et al., arXiv 2211.14361) and FaSTrack (Herbert et al., arXiv
1703.07373): keep the fast planner, check its plan, repair it, or fall back.

- ``onboard`` (:class:`OnboardGuard`) — what a vehicle without a map can do, from the policy's own
  outputs: among the modes the policy predicts clear of its own predicted ground, fly the one with
  the lowest predicted collision cost (the policy's own rule otherwise); lift every waypoint, and
  every point between two waypoints, to at least ``clearance_m`` above the *predicted* terrain
  (:class:`PredictedTerrain`: the flight's fused estimate plus ``k_sigma`` of its measured standard
  deviations, :mod:`models.flight.calibration`). Between two waypoints the floor is also the
  higher of their two floors: where nothing was predicted, the terrain between them is unknown.
- ``map`` (:class:`MapGuard`) — the server holds the map: keep every waypoint, and every 0.15 m
  sample of the flyable path between them, inside the expert's band ``[Elevation_min,
  Elevation_max]`` (``margin_m`` inside it), as the expert itself flies.
- ``none`` (:class:`Guard`) — the policy's waypoints as they are.

Lifting keeps the Dubins airplane's climb limit: :func:`fit_profile` returns the smallest change of
the altitude profile that puts it above the floor (and, where possible, under the ceiling) with a
slope of at most ``tan(max_climb)`` against horizontal arc length, the start (and the end, when it is
the goal) pinned. The horizontal curve is untouched, so its turn radius is too.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, ClassVar, Literal

import numpy as np

from terrains.elevation_map import ElevationMap, elevations_at
from terrains.errors import NoeError, Refusal
from terrains.layers import ElevationLayers

from .predicted_terrain import PredictedTerrain

if TYPE_CHECKING:
    from ..policy.inference import PolicyPlan
    from .flyable import FlyablePath

GuardName = Literal["none", "onboard", "map"]
"""Which guard runs around a policy's plan."""
GUARDS: tuple[GuardName, ...] = typing.get_args(GuardName)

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


Band = tuple[np.ndarray, np.ndarray]
"""(floor, ceiling) altitudes at a set of points."""


class Guard:
    """The ``none`` guard, and what every guard answers: which mode is flown, whether the plan is
    repaired, and the band (floor and ceiling) a repaired plan is fitted into. One instance serves
    every flight of a rollout; what a guard learns on one flight lives in that flight's
    :class:`PredictedTerrain`."""

    name: ClassVar[GuardName] = "none"
    repairs: ClassVar[bool] = False
    """Whether the plan is made flyable (Owen curves) inside the guard's band. A repairing guard
    answers for its plans: an unsafe step ends the rollout. Unrepaired, the policy's own polyline is
    flown, and only a crash ends it."""

    def refuse_goal(self, goal: np.ndarray) -> Refusal | None:
        """Why no flight under this guard can end at ``goal`` (on the map, above the terrain); None if one can."""
        return None

    def choose(self, plan: PolicyPlan, position: np.ndarray, facing_yaw: float,
               memory: PredictedTerrain) -> tuple[int, np.ndarray, PredictedTerrain | None]:
        """The mode flown, the ground predicted under every waypoint of every mode (M, N_T), and
        what the guard knows of the terrain between waypoints (None: nothing): the policy's own
        lowest-cost mode and predicted elevations."""
        return plan.chosen, plan.elevations, None

    def waypoint_band(self, points: np.ndarray, predicted: np.ndarray | None,
                      final: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(keep, floor, ceiling): which of the pose and waypoints (K, 3) are kept, and the band of
        the kept waypoints after the pose. ``predicted`` is the ground under each waypoint (None
        without a plan); with ``final`` the last point is the goal, which has no prediction."""
        n = len(points) - 1
        return np.ones(len(points), dtype=bool), np.full(n, -np.inf), np.full(n, np.inf)

    def sample_band(self, fly: FlyablePath, waypoint_floor: np.ndarray, terrain: PredictedTerrain | None) -> Band:
        """The band at every sample of the flyable curve through the kept waypoints, whose floors
        (after the pose) are ``waypoint_floor``; ``terrain`` is what :meth:`choose` returned."""
        n = len(fly.positions)
        return np.full(n, -np.inf), np.full(n, np.inf)


@dataclass(frozen=True, eq=False)
class OnboardGuard(Guard):
    """No map: the floor is ``clearance_m`` over the ground the policy predicted, fused over the
    flight, plus ``k_sigma`` of that estimate's standard deviations; among the modes predicted clear
    of it, the lowest cost."""

    clearance_m: float
    """Clearance kept over the predicted ground (the lower layer's)."""
    k_sigma: float
    """Margin in standard deviations of the fused estimate (:class:`PredictedTerrain`), from the
    calibration of the predictions' errors (:mod:`models.flight.calibration`)."""
    fov_deg: float
    """Vertical field of view of the policy's forward camera, whose predicted depth it reads."""
    name: ClassVar[GuardName] = "onboard"
    repairs: ClassVar[bool] = True

    def __post_init__(self) -> None:
        for f in ("clearance_m", "k_sigma"):
            if not getattr(self, f) >= 0:
                raise NoeError(f"OnboardGuard.{f} must be non-negative, got {getattr(self, f)!r}")
        if not 0 < self.fov_deg < 180:
            raise NoeError(f"OnboardGuard.fov_deg must be in (0, 180), got {self.fov_deg!r}")

    def choose(self, plan: PolicyPlan, position: np.ndarray, facing_yaw: float,
               memory: PredictedTerrain) -> tuple[int, np.ndarray, PredictedTerrain | None]:
        memory.add_depth(plan.depth_m, position, facing_yaw, self.fov_deg)
        memory.add_elevations(plan.modes[..., :2], plan.elevations, position)
        ground = memory.upper(plan.modes[..., :2].reshape(-1, 2), self.k_sigma).reshape(plan.elevations.shape)
        return choose_mode(plan.modes, plan.costs, ground), ground, memory

    def waypoint_band(self, points: np.ndarray, predicted: np.ndarray | None,
                      final: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if predicted is None:  # the last few metres to the goal, flown without a plan
            return super().waypoint_band(points, predicted, final)
        ground = np.append(predicted, predicted[-1]) if final else predicted
        floor = np.asarray(ground, dtype=np.float64) + self.clearance_m
        return np.ones(len(points), dtype=bool), floor, np.full_like(floor, np.inf)

    def sample_band(self, fly: FlyablePath, waypoint_floor: np.ndarray, terrain: PredictedTerrain | None) -> Band:
        """Between two waypoints the higher of their floors, and over what the flight has predicted."""
        p = fly.positions
        kept_floor = np.concatenate([[-np.inf], waypoint_floor])[fly.kept]
        seg = np.minimum(np.floor(fly.segment).astype(int), len(fly.kept) - 2)
        floor = np.maximum(kept_floor[seg], kept_floor[seg + 1])
        if terrain is not None:
            floor = np.maximum(floor, terrain.upper(p[:, :2], self.k_sigma) + self.clearance_m)
        return floor, np.full(len(p), np.inf)


@dataclass(frozen=True, eq=False)
class MapGuard(Guard):
    """The map: waypoints off it are dropped, the rest and every sample kept inside the expert's band."""

    emap: ElevationMap
    """The map the vehicle flies over."""
    layers: ElevationLayers
    """The expert's elevation layers over it."""
    margin_m: float
    """Kept this far inside the band, so that the exact dense check of the flown samples
    (:func:`models.expert.verification.verify_path`) still passes."""
    name: ClassVar[GuardName] = "map"
    repairs: ClassVar[bool] = True

    def __post_init__(self) -> None:
        if not self.margin_m >= 0:
            raise NoeError(f"MapGuard.margin_m must be non-negative, got {self.margin_m!r}")

    def refuse_goal(self, goal: np.ndarray) -> Refusal | None:
        lo, hi = (float(v[0]) for v in band(self.layers, goal[None, :2], 0.0))
        if lo <= goal[2] <= hi:
            return None
        return Refusal(f"the goal z = {goal[2]:.1f} m is outside the elevation layers ({lo:.1f}..{hi:.1f} m) "
                       "that the map guard keeps to")

    def waypoint_band(self, points: np.ndarray, predicted: np.ndarray | None,
                      final: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        inside = np.asarray(self.emap.contains(points[:, 0], points[:, 1]), dtype=bool)
        inside[0] = True  # the pose is where the vehicle is
        return (inside, *band(self.layers, points[inside][1:, :2], self.margin_m))

    def sample_band(self, fly: FlyablePath, waypoint_floor: np.ndarray, terrain: PredictedTerrain | None) -> Band:
        return band(self.layers, fly.positions[:, :2], self.margin_m)


def make_guard(name: str, *, emap: ElevationMap, layers: ElevationLayers, clearance_m: float,
               band_margin_m: float, onboard_k_sigma: float, fov_deg: float) -> Guard:
    """The guard called ``name`` (one of :data:`GUARDS`) over a map and its layers."""
    if name == "map":
        return MapGuard(emap, layers, band_margin_m)
    if name == "onboard":
        return OnboardGuard(clearance_m, onboard_k_sigma, fov_deg)
    if name == "none":
        return Guard()
    raise NoeError(f"guard must be one of {', '.join(GUARDS)}, got {name!r}")


def choose_mode(modes: np.ndarray, costs: np.ndarray, predicted_ground: np.ndarray) -> int:
    """The onboard guard's mode: the lowest predicted cost among the modes predicted clear of the
    predicted ground at every waypoint, or the lowest cost of all when none is."""
    clear = (modes[..., 2] > predicted_ground).all(axis=1)  # (M,)
    candidates = np.flatnonzero(clear) if clear.any() else np.arange(len(costs))
    return int(candidates[np.argmin(costs[candidates])])


def band(layers: ElevationLayers, xy: np.ndarray, margin_m: float) -> Band:
    """(floor, ceiling) of the map guard at points (N, 2): the layers, ``margin_m`` inside."""
    x, y = np.asarray(xy, dtype=np.float64).T
    lower, upper = elevations_at((layers.lower, layers.upper), x, y)
    lo = np.asarray(lower, dtype=np.float64) + margin_m
    hi = np.asarray(upper, dtype=np.float64) - margin_m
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
