"""Flyable paths: a policy's waypoints turned into Owen (Dubins airplane) curves the vehicle can fly.

A student's plan is ten points about 10 m apart; the straight polyline through them has corners no
aircraft with a 3 m turn radius can fly, and segments steeper than its climb limit (3-4 % of the
segments of the shipped checkpoints). :func:`flyable_path` puts an OMPL Owen curve between each
two consecutive waypoints (``models.expert.owen``: turn radius 3 m, flight-path angle at most
0.6 rad), each waypoint's heading along the line from the point before it to the point after it,
the first heading the vehicle's own; and samples the curve every 0.15 m as the expert's paths are.

Repairs, each counted (``Repairs``):

- *bunched* waypoints, closer than ``min_spacing_m`` (horizontally) to the last one kept, are
  dropped: a Dubins curve to a point a metre ahead at another heading is a loop;
- a waypoint no Owen curve reaches with its heading (OMPL has none for some steep, short pairs) is
  reached with the heading turned a quarter or half a turn: a longer curve climbs more, and the
  point stays where it is (on 2-12 m hops with climbs up to 80 m one of the turns always worked);
  a point none reaches would be *dropped*.

"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import ExpertConfig
from ..expert.owen import owen_space, owen_state, sample_quaternions, sample_states, segment_length

CLIMB_MARGIN = 1e-3
"""Owen curves climb at most ``(1 - CLIMB_MARGIN)`` times the limit, a guard's profile at most
``(1 - CLIMB_MARGIN / 2)`` times: the straight chord between two 0.15 m samples of a climbing turn
is steeper than the curve itself (by about 3e-5 rad at 3 m), and the profile, measured on chords,
must take an Owen curve at its steepest as it is."""


def climb_limit_rad(expert: ExpertConfig) -> float:
    """The steepest flight-path angle of the Owen curves of a flyable path."""
    return expert.owen_climb_rad * (1.0 - CLIMB_MARGIN)


def profile_slope(expert: ExpertConfig) -> float:
    """The steepest |dz / ds| (s horizontal, on the samples' chords) a guard's altitude profile uses."""
    return math.tan(expert.owen_climb_rad * (1.0 - CLIMB_MARGIN / 2))


@dataclass(frozen=True)
class FlyablePath:
    """Owen curves through waypoints, sampled."""

    positions: np.ndarray
    """(T, 3) samples every ``step_m`` of arc length, the start first."""
    yaws: np.ndarray
    """(T,) heading of each sample, radians."""
    segment: np.ndarray
    """(T,) ``i + f``: sample between kept point i and i + 1 (0 = the start), fraction f of that curve."""
    kept: np.ndarray
    """(K,) indices into the given points (0 = the start) of the points the curve goes through."""
    points: np.ndarray
    """(K, 3) the points it goes through."""
    dropped: int
    """Points left out (bunched, or unreachable)."""

    @property
    def quaternions_wxyz(self) -> np.ndarray:
        """(T, 4) attitudes: the Owen heading, the flight-path pitch, no roll (as the expert's)."""
        return sample_quaternions(self.positions, self.yaws)

    def with_altitudes(self, z: np.ndarray) -> FlyablePath:
        """The same horizontal curve with new altitudes (a guard's profile)."""
        positions = self.positions.copy()
        positions[:, 2] = z
        return FlyablePath(positions, self.yaws, self.segment, self.kept, self.points, self.dropped)


def waypoint_yaws(points: np.ndarray, start_yaw: float) -> np.ndarray:
    """Heading at each point: the start's own, then along the line from the previous point to the next,
    the last along its incoming segment."""
    yaws = np.empty(len(points))
    yaws[0] = start_yaw
    if len(points) > 2:
        d = points[2:, :2] - points[:-2, :2]
        yaws[1:-1] = np.arctan2(d[:, 1], d[:, 0])
    d = points[-1, :2] - points[-2, :2]
    yaws[-1] = math.atan2(d[1], d[0])
    return yaws


def spaced(points: np.ndarray, min_spacing_m: float) -> np.ndarray:
    """Indices of the points kept: each at least ``min_spacing_m`` (horizontally) from the last kept,
    the start and the last point always kept (a last point too close replaces the one before it)."""
    keep = [0]
    for i in range(1, len(points)):
        if np.hypot(*(points[i, :2] - points[keep[-1], :2])) >= min_spacing_m:
            keep.append(i)
    last = len(points) - 1
    if keep[-1] != last:
        if len(keep) > 1:
            keep[-1] = last
        else:
            keep.append(last)
    return np.asarray(keep)


def flyable_path(start_yaw: float, points: np.ndarray, expert: ExpertConfig, *,
                 min_spacing_m: float) -> FlyablePath | None:
    """Owen curves from ``points[0]`` (heading ``start_yaw``) through the other points, sampled.

    None when no point after the start can be reached (the plan does not move the vehicle).
    """
    points = np.asarray(points, dtype=np.float64)
    kept = list(spaced(points, min_spacing_m))
    if len(kept) < 2 or np.hypot(*(points[kept[-1], :2] - points[0, :2])) < min(min_spacing_m, 1.0):
        return None
    space = owen_space(expert.turn_radius_m, climb_limit_rad(expert))
    chosen = points[kept].copy()
    yaws = waypoint_yaws(chosen, start_yaw)
    states = [owen_state(space, (*chosen[0], yaws[0]))]
    lengths: list[float] = []
    out_kept, out_points = [kept[0]], [chosen[0]]
    dropped = len(points) - len(kept)
    for i in range(1, len(chosen)):
        target = chosen[i]
        state, length = _reach(space, states[-1], target, yaws[i])
        if length is None:
            dropped += 1
            continue
        states.append(state)
        lengths.append(length)
        out_kept.append(kept[i])
        out_points.append(target)
    if len(states) < 2:
        return None
    positions, sample_yaws, segment = sample_states(space, states, expert.step_m, lengths)
    return FlyablePath(positions, sample_yaws, segment, np.asarray(out_kept), np.asarray(out_points), dropped)


def _reach(space: object, start: object, target: np.ndarray, yaw: float) -> tuple[object, float | None]:
    """The Owen state at ``target`` and the curve's length from ``start``: with heading ``yaw``, or,
    where OMPL has no curve so (steep and short), with the heading turned a quarter or half a turn,
    which lengthens the curve enough to climb; the point itself does not move."""
    for turn in (0.0, math.pi / 2, -math.pi / 2, math.pi):
        state = owen_state(space, (float(target[0]), float(target[1]), float(target[2]), yaw + turn))
        length = segment_length(space, start, state)
        if length is not None:
            return state, length
    return state, None
