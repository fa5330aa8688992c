"""The camera images of a policy plan as the wire carries them: base64 PNGs (:class:`server.messages.PlanImages`).

RGB is 8-bit (H, W, 3); depth a 16-bit grey PNG whose value 65535 stands for ``depth_max_m``, the
camera's far clip, beyond which depth is clipped anyway.
"""

from __future__ import annotations

import base64
import io

import numpy as np

from .messages import PlanImages


def encode_png(image: np.ndarray) -> str:
    """Base64 PNG of a uint8 (H, W, 3) RGB or a uint16 (H, W) grey image."""
    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG")
    return base64.b64encode(buffer.getvalue()).decode()


def decode_png(data: str) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(base64.b64decode(data))))


def encode_depth_png(depth_m: np.ndarray, depth_max_m: float) -> str:
    """Depth in metres as the 16-bit PNG that :class:`PlanImages` documents."""
    scaled = np.clip(np.asarray(depth_m, dtype=np.float64) / depth_max_m, 0.0, 1.0) * 65535.0
    return encode_png(np.round(scaled).astype(np.uint16))


def decode_images(images: PlanImages) -> dict[str, np.ndarray]:
    """The images of a reply decoded: uint8 (H, W, 3) RGB, float32 (H, W) depth in metres."""

    def depth(data: str) -> np.ndarray:
        return decode_png(data).astype(np.float32) / 65535.0 * images.depth_max_m

    return {"rgb_forward": decode_png(images.rgb_forward), "rgb_tilted": decode_png(images.rgb_tilted),
            "depth": depth(images.depth), "predicted_depth": depth(images.predicted_depth)}
