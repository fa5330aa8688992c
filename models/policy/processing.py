"""The policy's input and output processing (paper Section 4.4: "heading / 100, log depth / 10, RGB / 255").

One module, free of torch, used wherever images, depth or the heading vector cross into or out of
the network: the dataset (:mod:`models.data.storage`), inference (:mod:`models.policy.inference`),
the samples (:mod:`models.data.samples`), evaluation (:mod:`models.evaluation.metrics`), its
figures and the contact sheet. The scales come from :class:`models.config.DataConfig`
(``heading_scale``, ``log_depth_scale``); only the 8-bit RGB range is fixed.

Every function keeps its input's floating dtype, and every caller gets the same arithmetic bit for
bit (tested), so that data, training and plans agree to the last bit.
"""

from __future__ import annotations

import numpy as np

RGB_SCALE = 255.0
"""8-bit camera images are divided by this into [0, 1]."""
MIN_DEPTH_M = 1e-3
"""Depth is clipped to at least this before its logarithm (a zero would be -inf)."""


def rgb_input(rgb: np.ndarray) -> np.ndarray:
    """(..., H, W, 3) uint8 camera images -> (..., 3, H, W) float32 in [0, 1], contiguous."""
    scaled = np.asarray(rgb, dtype=np.float32) / RGB_SCALE
    return np.ascontiguousarray(np.moveaxis(scaled, -1, -3))


def log_depth(depth_m: np.ndarray | float, scale: float) -> np.ndarray:
    """Depth in metres -> the network's scaled log depth ``log(max(depth, 1 mm)) / scale``, float32."""
    return (np.log(np.maximum(depth_m, MIN_DEPTH_M)) / scale).astype(np.float32)


def depth_from_log(scaled_log_depth: np.ndarray, scale: float) -> np.ndarray:
    """The network's scaled log depth -> depth in metres (the inverse of :func:`log_depth`), same dtype."""
    return np.exp(scale * np.asarray(scaled_log_depth))


def heading_input(heading: np.ndarray, scale: float) -> np.ndarray:
    """A heading vector in metres (yaw frame) -> the network's input, divided by ``scale``."""
    return np.asarray(heading) / scale


def heading_metres(heading_in: np.ndarray, scale: float) -> np.ndarray:
    """The network's heading input -> metres (the inverse of :func:`heading_input`)."""
    return np.asarray(heading_in) * scale
