"""The exported policy on onnxruntime: arrays in, the torch model's outputs out, no torch needed.

An export (:mod:`models.policy.onnx_export`) has four inputs (``rgb_forward``, ``rgb_tilted``
(B, 3, H, W) in [0, 1], ``attitude`` (B, 2), ``heading`` (B, 3)) and the four outputs of
``models.policy.output.PolicyOutput``, with a dynamic batch axis; the run's configuration, method,
terrain/dataset identity and the SHA-256 of the checkpoint file (:func:`checkpoint_sha256`) travel
in its metadata, so :class:`OnnxPolicy` needs no checkpoint, and :mod:`models.policy.onnx_cache`
can tell whether an export is of the checkpoint beside it. This is what the server runs.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from terrains.errors import NoeError

from ..config import NoeConfig
from .output import PolicyOutput

INPUTS = ("rgb_forward", "rgb_tilted", "attitude", "heading")
"""The graph's inputs, in the network's order."""
OUTPUTS = PolicyOutput._fields
"""The graph's outputs, :class:`PolicyOutput`'s fields."""


def checkpoint_sha256(path: str | Path) -> str:
    """Hex SHA-256 of a checkpoint file's bytes: the key that ties an export to its checkpoint."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class OnnxPolicy:
    """The exported policy under onnxruntime: arrays in, a ``PolicyOutput`` of arrays out."""

    def __init__(self, path: str | Path, *, threads: int | None = None) -> None:
        try:
            import onnxruntime as ort
        except ImportError:
            raise NoeError("onnxruntime is not installed: pip install 'noe[serve]'") from None

        path = Path(path)
        if not path.is_file():
            raise NoeError(f"ONNX model {path} does not exist")
        self.path = path
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads or 0  # 0: onnxruntime's default
        try:
            self.session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own untyped errors on bad files
            raise NoeError(f"ONNX model {path} cannot be loaded ({str(exc).splitlines()[0]})") from None
        meta = self.session.get_modelmeta().custom_metadata_map
        if "noe_config" not in meta:
            raise NoeError(f"ONNX model {path} was not exported by noe (no configuration in its metadata)")
        self.config = NoeConfig.from_dict(json.loads(meta["noe_config"]))
        self.method = meta["noe_method"]
        self.terrain_id = meta["noe_terrain_id"]
        self.dataset_id = meta["noe_dataset_id"]
        self.checkpoint_sha256: str | None = meta.get("noe_checkpoint_sha256")
        """SHA-256 of the checkpoint it was exported from (None where the export does not record it)."""

    def __call__(self, rgb_forward: np.ndarray, rgb_tilted: np.ndarray, attitude: np.ndarray,
                 heading: np.ndarray) -> PolicyOutput:
        feeds = dict(zip(INPUTS, (np.ascontiguousarray(a, dtype=np.float32)
                                  for a in (rgb_forward, rgb_tilted, attitude, heading)), strict=True))
        return PolicyOutput(*self.session.run(list(OUTPUTS), feeds))
