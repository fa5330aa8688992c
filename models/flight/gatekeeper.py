"""Gatekeeper commits: a plan is flown only while a verified way out exists from where it ends.

After Agrawal and Panagou's *gatekeeper* (arXiv 2211.14361; on a fixed-wing UAV in ReRoot, 2025): the
vehicle always flies a *committed* trajectory, a nominal stretch followed by a backup that ends in a
safe set. A new candidate (a policy's plan, guarded and made flyable, or the next stretch of the
expert's path) is committed only if a backup from its end passes the independent check; otherwise the
vehicle keeps flying what it has, which ends in its current backup. So the vehicle is safe for all
future time, not only along the plans that happened to be checked.

For a fixed-wing the safe set is a loiter, as in ethz-asl/terrain-navigation, whose every path ends in a
loiter circle: a circle tangent to the vehicle's heading at the end of the stretch, left or right, at the
turn radius grown for the wind (a circle flown at bank limit in a wind ``w`` drifts to a ground radius of
about ``R (1 + w / V)^2``), above the lower elevation layer all round, level, or climbing out first at
the climb limit to the altitude where the level circle clears the layer. The lower layer keeps
``min_clearance_m`` of Euclidean distance from the terrain, so the tracking error of the flown vehicle
stays clear of the ground while it is under that distance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from terrains.elevation_map import ElevationMap
from terrains.layers import ElevationLayers

from ..config import ExpertConfig
from ..expert.verification import PathVerification, verify_path
from .fixed_wing import Wind

STILL_AIR = Wind()
CLIMB_OUT_FRACTION = 0.9
"""A climb-out climbs at this fraction of the steepest flight-path angle."""
LOITER_MARGIN = 0.1
"""The loiter radius is the wind-grown turn radius plus this share of it, for the tracking error."""
LAYER_MARGIN_M = 0.25
"""A backup's level circle keeps at least this far above the lower layer."""
CLIMB_OUT_CLEARANCE_SHARE = 0.5
"""A climb-out that starts under the lower layer keeps at least this share of ``min_clearance_m``
above the terrain (the near-miss line)."""


@dataclass(frozen=True)
class Loiter:
    """A backup: the circle the vehicle can fly for ever from the end of a committed stretch."""

    centre: np.ndarray
    """(2,) the circle's centre, x and y."""
    radius_m: float
    """Its radius on the ground."""
    z: float
    """Its altitude once any climb-out is done."""
    direction: int
    """+1 counter-clockwise (a left turn), -1 clockwise."""
    entry: np.ndarray
    """(3,) where it is joined: the end of the committed stretch."""
    entry_yaw: float
    """The heading there, tangent to the circle."""
    check: PathVerification
    """The independent check of one climb-out and one full turn."""

    def positions(self, expert: ExpertConfig, turns: float = 1.0) -> np.ndarray:
        """(T, 3) from the entry: the climb-out, if any, then ``turns`` level turns, every ``expert.step_m``."""
        return _loiter_positions(self.centre, self.radius_m, self.direction, self.entry, self.z, expert, turns)

    def to_wire(self) -> dict[str, float]:
        """The ``backup`` of a pose message: ``{"x", "y", "z", "radius_m"}``."""
        return {"x": float(self.centre[0]), "y": float(self.centre[1]), "z": float(self.z),
                "radius_m": float(self.radius_m)}


def climbing_loiter(loiter: Loiter, layers: ElevationLayers) -> Loiter:
    """The same circle climbing on to the top of the band round it (the upper layer's lowest point
    on the ring, ``LAYER_MARGIN_M`` under it): a holding pattern that gains height for a plan that
    could not climb straight on. Its ``check`` stays the level loiter's."""
    ring = _ring(loiter.centre, loiter.radius_m, layers.upper.resolution_m)
    top = float(np.min(layers.upper.elevation(ring[:, 0], ring[:, 1]))) - LAYER_MARGIN_M
    return replace(loiter, z=max(loiter.z, top))


def loiter_yaws(positions: np.ndarray, loiter: Loiter) -> np.ndarray:
    """The heading at each of a loiter's positions: tangent to its circle, in its direction."""
    angle = np.arctan2(positions[:, 1] - loiter.centre[1], positions[:, 0] - loiter.centre[0])
    return np.asarray(angle + loiter.direction * math.pi / 2)


def loiter_radius_m(expert: ExpertConfig, wind: Wind) -> float:
    """The ground radius a backup circle is planned at in this wind."""
    grown = expert.turn_radius_m * (1.0 + wind.worst_speed_mps / expert.cruise_speed_mps) ** 2
    return grown * (1.0 + LOITER_MARGIN)


def backup_at(position: np.ndarray, yaw: float, emap: ElevationMap, layers: ElevationLayers, expert: ExpertConfig,
              wind: Wind = STILL_AIR) -> Loiter | None:
    """The verified loiter from a pose (of the two turn directions, the one with the lower circle), or None."""
    radius = loiter_radius_m(expert, wind)
    candidates = [_verified_loiter(np.asarray(position, dtype=np.float64), yaw, direction, radius, emap, layers,
                                   expert) for direction in (1, -1)]
    found = [loiter for loiter in candidates if loiter is not None]
    return min(found, key=lambda loiter: loiter.z) if found else None


def _verified_loiter(position: np.ndarray, yaw: float, direction: int, radius: float, emap: ElevationMap,
                     layers: ElevationLayers, expert: ExpertConfig) -> Loiter | None:
    """The loiter on one side: level at the entry's altitude if that clears the lower layer all round,
    else climbing out to the altitude that does; None if it leaves the map or fails a check."""
    centre = position[:2] + direction * radius * np.array([-math.sin(yaw), math.cos(yaw)])
    ring = _ring(centre, radius, emap.resolution_m)
    if not np.all(emap.contains(ring[:, 0], ring[:, 1])):
        return None
    floor = float(np.max(layers.lower.elevation(ring[:, 0], ring[:, 1]))) + LAYER_MARGIN_M
    z = max(float(position[2]), floor)
    path = _loiter_positions(centre, radius, direction, position, z, expert)
    check = verify_path(path, emap, expert, layers)
    x, y, h = path.T
    level = h >= z - 1e-9
    clearance = h - np.asarray(emap.elevation(x, y))
    climb_clear = clearance[~level] >= CLIMB_OUT_CLEARANCE_SHARE * expert.min_clearance_m
    if not (check.safe and np.all(climb_clear)):
        return None
    return Loiter(centre, radius, z, direction, position.copy(), float(yaw), check)


def _ring(centre: np.ndarray, radius: float, resolution_m: float) -> np.ndarray:
    """(N, 2) points round a circle, at most half a grid cell apart."""
    angles = np.linspace(0.0, 2.0 * math.pi, max(64, 2 * int(2.0 * math.pi * radius / resolution_m)))
    return centre + radius * np.column_stack([np.cos(angles), np.sin(angles)])


def _loiter_positions(centre: np.ndarray, radius: float, direction: int, entry: np.ndarray, z: float,
                      expert: ExpertConfig, turns: float = 1.0) -> np.ndarray:
    """Samples every ``expert.step_m`` from the entry round the circle: climbing at the climb-out
    slope until ``z``, then ``turns`` level turns."""
    climb_m = max(z - float(entry[2]), 0.0)
    slope = math.tan(CLIMB_OUT_FRACTION * expert.max_climb_rad)
    horizontal = climb_m / slope + turns * 2.0 * math.pi * radius
    s = np.append(np.arange(0.0, horizontal, expert.step_m), horizontal)
    angle = math.atan2(entry[1] - centre[1], entry[0] - centre[0]) + direction * s / radius
    heights = np.minimum(float(entry[2]) + slope * s, max(z, float(entry[2])))
    return np.column_stack([centre[0] + radius * np.cos(angle), centre[1] + radius * np.sin(angle), heights])
