"""The onboard cameras: their configuration and poses.

Poses are a position plus a quaternion in ``wxyz`` order (as viser and MuJoCo use), rotating
body to world. The body frame is x forward, y left, z up; the tilted camera is the forward
one pitched down by ``tilt_deg`` about the body y axis.
"""

from __future__ import annotations

from dataclasses import dataclass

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
