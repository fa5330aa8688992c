"""The Dubins airplane in OMPL (``ompl.base.OwenStateSpace``): states, segments, and their samples.

Shared by the expert (its RRT* solution) and the flyable paths of ``models.flight`` (segments
through a policy's guarded waypoints), so that both sample their curves the same way: one
position every ``step_m`` of arc length (the cruise speed times the time step, 0.15 m), yaw from
the Owen state, pitch the flight-path angle of the segment leaving the sample, roll 0 (the model
has none).

OMPL's Owen space has no curve for some steep, short pairs: ``getPath(a, b)`` is None while
``distance`` stays finite and ``interpolate`` stays at ``a``; :func:`segment_length` returns None for those, so callers can
repair them instead of sampling a curve that does not exist.

OMPL is imported when a space is made, not with this module: the server imports the flight layer
at start, and one whose OMPL is missing must still start and say so.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from terrains.camera import quaternion_from_euler
from terrains.polyline import climb_angles

if TYPE_CHECKING:
    from ompl import base as ob

Pose = tuple[float, float, float, float]
"""(x, y, z, yaw) of one Owen state."""


def owen_space(turn_radius_m: float, max_climb_rad: float) -> ob.OwenStateSpace:
    """The Dubins airplane: minimum turn radius, maximum flight-path angle (no bounds needed to sample)."""
    from ompl import base as ob

    return ob.OwenStateSpace(turn_radius_m, max_climb_rad)


def owen_state(space: ob.OwenStateSpace, pose: Pose) -> ob.State:
    """An OMPL state at ``pose``."""
    state = space.allocState()
    state[0], state[1], state[2] = float(pose[0]), float(pose[1]), float(pose[2])
    state.setYaw(float(pose[3]))
    return state


def segment_length(space: ob.OwenStateSpace, a: ob.State, b: ob.State) -> float | None:
    """Length of the Owen curve from ``a`` to ``b``; None where OMPL has no such curve (the path
    OMPL's ``distance`` measures, solved once)."""
    path = space.getPath(a, b)
    return None if path is None else float(path.length())


def sample_states(space: ob.OwenStateSpace, states: list, step_m: float,
                  lengths: list[float] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions (T, 3), yaws (T,) and segment parameters (T,) every ``step_m`` of arc length.

    The curve runs through ``states`` segment by segment; ``lengths`` are the segments' lengths
    (computed when not given). The segment parameter of a sample is ``i + f``: segment i, fraction
    f of its length, so a caller can tell which two states each sample lies between. Which segment
    and fraction each sample has is worked out over all samples at once; OMPL is called once a
    sample, for the point itself.
    """
    if lengths is None:
        lengths = [float(space.distance(a, b)) for a, b in zip(states[:-1], states[1:], strict=True)]
    total = float(sum(lengths))
    arc = np.append(np.arange(0.0, total, step_m), total)
    seg, frac = segment_fractions(arc, lengths)
    scratch = space.allocState()
    interpolate, rows = space.interpolate, []
    for i, f in zip(seg.tolist(), frac.tolist(), strict=True):
        interpolate(states[i], states[i + 1], f, scratch)
        rows.append((scratch[0], scratch[1], scratch[2], scratch.getYaw()))
    out = np.array(rows)
    return out[:, :3], out[:, 3], seg + frac


def segment_fractions(arc: np.ndarray, lengths: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """(segment index, fraction of its length) of each arc length along segments of ``lengths``:
    the first segment whose end is at or past it (the last for any beyond), 0 on a segment of no length."""
    starts = [0.0]
    for each in lengths[:-1]:
        starts.append(starts[-1] + each)  # the running sum, as a walk along the segments adds them
    start, length = np.asarray(starts), np.asarray(lengths, dtype=np.float64)
    seg = np.minimum(np.searchsorted(start + length, arc, side="left"), len(lengths) - 1)
    positive = length[seg] > 0
    frac = np.where(positive, np.minimum(1.0, (arc - start[seg]) / np.where(positive, length[seg], 1.0)), 0.0)
    return seg, frac


def flight_path_angles(positions: np.ndarray) -> np.ndarray:
    """Pitch of each sample: the angle of the segment leaving it (the last repeats the one before)."""
    gamma = climb_angles(positions)
    return np.append(gamma, gamma[-1]) if len(gamma) else np.zeros(len(positions))


def sample_quaternions(positions: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    """(T, 4) wxyz attitudes of samples: the given yaw, the flight-path pitch, no roll."""
    pitch = flight_path_angles(positions)
    return np.asarray(quaternion_from_euler(np.zeros_like(yaws), pitch, yaws)).T.reshape(-1, 4)
