"""The onboard cameras: their configuration and poses.

Poses are a position plus a quaternion in ``wxyz`` order (as viser and MuJoCo use), rotating
body to world. The body frame is x forward, y left, z up; the tilted camera is the forward
one pitched down by ``tilt_deg`` about the body y axis.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import NoeError


@dataclass(frozen=True)
class CameraConfig:
    """The two onboard cameras: forward, and the same pitched down by ``tilt_deg``."""

    width: int = 64
    """Image width in pixels."""
    height: int = 64
    """Image height in pixels."""
    fov_deg: float = 90.0
    """Vertical field of view in degrees."""
    tilt_deg: float = 30.0
    """Downward pitch of the second camera relative to the forward one."""
    max_depth_m: float = 1000.0
    """Depth of sky and far pixels is clipped here before ``log``."""

    def __post_init__(self) -> None:
        for name in ("width", "height", "fov_deg", "max_depth_m"):
            if not getattr(self, name) > 0:
                raise NoeError(f"CameraConfig.{name} must be positive, got {getattr(self, name)!r}")


def tilt_rotation(tilt_deg: float) -> np.ndarray:
    """Body-frame rotation of the tilted camera: the forward one pitched down by ``tilt_deg`` about y."""
    c, s = np.cos(np.radians(tilt_deg)), np.sin(np.radians(tilt_deg))
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def camera_rays(camera: CameraConfig) -> np.ndarray:
    """(2, H, W, 3) the unit ray through every pixel's centre of the forward and the tilted camera,
    in the body frame (rows from the top, columns from the left)."""
    f = (camera.height / 2) / np.tan(np.radians(camera.fov_deg) / 2)
    cols, rows = np.meshgrid(np.arange(camera.width) + 0.5 - camera.width / 2,
                             np.arange(camera.height) + 0.5 - camera.height / 2)
    forward = np.stack([np.full_like(cols, f), -cols, -rows], axis=-1)  # right is -y, down is -z
    forward /= np.linalg.norm(forward, axis=-1, keepdims=True)
    return np.stack([forward, forward @ tilt_rotation(camera.tilt_deg).T])


def quaternion_from_euler(roll: float | np.ndarray, pitch: float | np.ndarray, yaw: float | np.ndarray) -> np.ndarray:
    """Body-to-world quaternion (w, x, y, z) from roll, pitch (nose up positive) and yaw (from +x, CCW);
    given arrays of angles (n,), the (4, n) quaternions.

    The rotation is ``Rz(yaw) @ Ry(-pitch) @ Rx(roll)`` in the x-forward, y-left, z-up body frame:
    a positive rotation about y-left would put the nose down, hence the sign on pitch.
    """
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(-pitch / 2), np.sin(-pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def euler_from_quaternion(wxyz: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`quaternion_from_euler`: (roll, pitch, yaw) with pitch nose up positive."""
    w, x, y, z = np.asarray(wxyz, dtype=np.float64) / np.linalg.norm(wxyz)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch_about_y = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return float(roll), float(-pitch_about_y), float(yaw)


def rotation_matrix(wxyz: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = np.asarray(wxyz, dtype=np.float64) / np.linalg.norm(wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def world_to_yaw_frame(points: np.ndarray, position: np.ndarray, yaw: float) -> np.ndarray:
    """World points (..., 3) into the *yaw frame* of a pose: origin at ``position``, x along
    the heading ``yaw`` (horizontal), y left, z up. Roll and pitch are left out on purpose, so
    labels do not swing with the attitude; the attitude is a separate input of the policy."""
    c, s = np.cos(yaw), np.sin(yaw)
    d = np.asarray(points, dtype=np.float64) - np.asarray(position, dtype=np.float64)
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], d[..., 2]], axis=-1)


def yaw_frame_to_world(points: np.ndarray, position: np.ndarray, yaw: float) -> np.ndarray:
    """Inverse of :func:`world_to_yaw_frame`: world = position + Rz(yaw) @ local."""
    c, s = np.cos(yaw), np.sin(yaw)
    p = np.asarray(points, dtype=np.float64)
    world = np.stack([c * p[..., 0] - s * p[..., 1], s * p[..., 0] + c * p[..., 1], p[..., 2]], axis=-1)
    return world + np.asarray(position, dtype=np.float64)
