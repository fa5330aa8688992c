"""What the student policy predicts, as one named tuple free of torch.

The network (``models.policy.network``) returns it with torch tensors; the inference runners
(``models.policy.inference``, ``models.policy.onnx_runtime``) with numpy arrays, so that a deployment on
onnxruntime needs no torch at all.
"""

from __future__ import annotations

from typing import Any, NamedTuple


class PolicyOutput(NamedTuple):
    """Everything the network predicts for a batch of B samples (M modes, N_T waypoints)."""

    log_depth: Any
    """(B, 1, H, W) forward log depth divided by ``DataConfig.log_depth_scale`` (10)."""
    waypoints: Any
    """(B, M, N_T, 3) yaw-frame waypoints in metres."""
    cost: Any
    """(B, M) predicted collision cost of each mode."""
    elevation: Any
    """(B, M, N_T) predicted ``Elevation(x, y) - z_vehicle`` at each waypoint, metres."""
