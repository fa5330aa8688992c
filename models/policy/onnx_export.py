"""ONNX export of a trained policy, for :class:`models.policy.onnx_runtime.OnnxPolicy` to run without torch.

    noe export-onnx                              # the shipped models/checkpoints/{bc,ours}.onnx, again
    noe export-onnx --checkpoint ours.pt         # ours.onnx beside it
    noe export-onnx --checkpoint ours.pt --out elsewhere/ours.onnx

The graph's inputs, outputs and metadata are those :mod:`models.policy.onnx_runtime` reads, so
``models.policy.inference.PolicyPlanner.load("ours.onnx")`` needs no checkpoint (nor torch). The
file is written atomically (:mod:`terrains.atomic`). Exported with torch's TorchScript-based
exporter (``dynamo=False``) at opset :data:`OPSET`: it needs no extra package and handles every
layer of the policy.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

from terrains.atomic import atomic_path

from ..config import NoeConfig
from .onnx_runtime import INPUTS, OUTPUTS, checkpoint_sha256

OPSET = 17
"""ONNX opset of the export (onnxruntime 1.17+ runs it)."""


def export_onnx(checkpoint_path: str | Path, out: str | Path) -> Path:
    """Write the checkpoint's policy as ONNX to ``out``, with its configuration as metadata."""
    import onnx
    import torch

    from .checkpoint import load_checkpoint
    from .network import build_policy

    ckpt = load_checkpoint(checkpoint_path)
    config: NoeConfig = ckpt["config"]
    model = build_policy(config)
    model.load_state_dict(ckpt["model"])
    model.eval()
    cam = config.camera
    example = (torch.rand(1, 3, cam.height, cam.width), torch.rand(1, 3, cam.height, cam.width),
               torch.zeros(1, config.policy.attitude_dim), torch.zeros(1, 3))
    meta = {"noe_config": json.dumps(config.to_dict()), "noe_method": ckpt["method"],
            "noe_terrain_id": ckpt["terrain_id"], "noe_dataset_id": ckpt["dataset_id"],
            "noe_checkpoint_sha256": checkpoint_sha256(checkpoint_path)}
    out = Path(out)
    with atomic_path(out) as tmp:
        with warnings.catch_warnings():  # the exporter's own notice that it is the legacy one (chosen above)
            warnings.simplefilter("ignore", DeprecationWarning)
            torch.onnx.export(model, example, str(tmp), input_names=list(INPUTS), output_names=list(OUTPUTS),
                              dynamic_axes={name: {0: "batch"} for name in (*INPUTS, *OUTPUTS)},
                              opset_version=OPSET, dynamo=False)
        graph = onnx.load(str(tmp))
        for key, value in meta.items():
            graph.metadata_props.add(key=key, value=value)
        onnx.save(graph, str(tmp))
    return out
