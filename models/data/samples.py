"""From an expert path to training samples: where samples sit, their heading vectors and labels.

Paper Section 3.1 and 4.3 with the choices of ``models.config``: samples every
``sample_every_m`` of arc length along the expert path (d = 10 m by default, the paper's; denser
start positions give more samples of the same path while the labels stay d apart); the heading vector of a sample is the position
``horizon_steps`` (H = 750) raw steps ahead minus the current one, clamped to the path's end,
divided by ``heading_scale``; the label is the N_T positions *after* the current one at arc
lengths s + k d (k = 1..N_T), linearly interpolated along the path and padded with the last point.

Both heading and labels are stored in the *yaw frame* of the sample's pose (origin at the
vehicle, x along its yaw, z up; ``terrains.camera.world_to_yaw_frame``), so that a policy trained
on them is invariant to where on the map and which way it flies. Evaluation and the server use
these same functions to build the policy's inputs and to read its outputs back into the world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrains.camera import euler_from_quaternion, world_to_yaw_frame
from terrains.errors import NoeError
from terrains.polyline import arc_length, points_at

from ..config import DataConfig
from ..policy.processing import heading_input


@dataclass(frozen=True)
class PathSample:
    """One training sample's geometry, before images."""

    index: int
    """Raw index of the sample's pose on the expert path."""
    position: np.ndarray
    """(3,) world position of the vehicle."""
    quaternion_wxyz: np.ndarray
    """(4,) body-to-world attitude."""
    yaw: float
    """Yaw of the pose, radians from +x counter-clockwise."""
    attitude: np.ndarray
    """(2,) roll and pitch in radians (pitch nose up positive)."""
    heading: np.ndarray
    """(3,) heading vector in the yaw frame, already divided by ``heading_scale``."""
    label: np.ndarray
    """(N_T, 3) label waypoints in the yaw frame, metres."""
    label_world: np.ndarray
    """(N_T, 3) the same waypoints in the world frame."""


def sample_indices(positions: np.ndarray, spacing_m: float) -> np.ndarray:
    """Raw indices of the samples: the first point at or after each arc length k d, k = 0, 1, ..."""
    s = arc_length(_check_path(positions))
    targets = np.arange(0.0, s[-1] + 1e-9, spacing_m)
    return np.unique(np.minimum(np.searchsorted(s, targets - 1e-9), len(s) - 1))


def heading_world(positions: np.ndarray, index: int, horizon_steps: int) -> np.ndarray:
    """h_t = p[min(t + H, T - 1)] - p[t] in the world frame, unscaled (paper Section 3.1)."""
    ahead = min(index + horizon_steps, len(positions) - 1)
    return np.asarray(positions[ahead], dtype=np.float64) - positions[index]


def label_positions(positions: np.ndarray, index: int, spacing_m: float, n_waypoints: int) -> np.ndarray:
    """(N_T, 3) world positions at arc length s_t + k d, k = 1..N_T, padded with the last point."""
    s = arc_length(positions)
    wanted = np.minimum(s[index] + spacing_m * np.arange(1, n_waypoints + 1), s[-1])
    return points_at(positions, s, wanted)


def sample_from_path(positions: np.ndarray, quaternions_wxyz: np.ndarray, index: int,
                     config: DataConfig) -> PathSample:
    """The sample at raw ``index`` of a path: pose, attitude, heading and labels (yaw frame)."""
    positions = _check_path(positions)
    if not 0 <= index < len(positions):
        raise NoeError(f"sample index {index} is outside a path of {len(positions)} points")
    roll, pitch, yaw = euler_from_quaternion(quaternions_wxyz[index])
    position = positions[index].astype(np.float64)
    world = label_positions(positions, index, config.spacing_m, config.n_waypoints)
    heading = world_to_yaw_frame(heading_world(positions, index, config.horizon_steps), np.zeros(3), yaw)
    return PathSample(
        index=int(index),
        position=position,
        quaternion_wxyz=np.asarray(quaternions_wxyz[index], dtype=np.float64),
        yaw=yaw,
        attitude=np.array([roll, pitch]),
        heading=heading_input(heading, config.heading_scale),
        label=world_to_yaw_frame(world, position, yaw),
        label_world=world,
    )


def samples_of_path(positions: np.ndarray, quaternions_wxyz: np.ndarray, config: DataConfig) -> list[PathSample]:
    """Every sample of one expert path, one every ``config.sample_every_m``."""
    if len(quaternions_wxyz) != len(positions):
        raise NoeError(f"path has {len(positions)} positions but {len(quaternions_wxyz)} quaternions")
    return [sample_from_path(positions, quaternions_wxyz, int(i), config)
            for i in sample_indices(positions, config.sample_every_m)]


def _check_path(positions: np.ndarray) -> np.ndarray:
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 2 or positions.shape[1] != 3 or len(positions) < 2:
        raise NoeError(f"a path is (T >= 2, 3) positions, got shape {positions.shape}")
    if not np.isfinite(positions).all():
        raise NoeError("path positions must be finite")
    return positions
