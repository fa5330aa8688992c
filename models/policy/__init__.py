"""The student policy (paper Section 3.2–3.3): network, losses, training, checkpoints and inference.

- ``network`` — :class:`StudentPolicy`, a pure ``nn.Module``;
- ``output`` — :class:`PolicyOutput`, what it predicts, free of torch;
- ``losses`` — the six-term objective (and L_flyability) as plain functions of tensors;
- ``training`` — ``train_step``, ``validate`` and the loop :func:`fit`;
- ``checkpoint`` — saving and loading checkpoints safely;
- ``inference`` — :class:`PolicyPlanner`: images and a pose in, a world-frame path out;
- ``onnx_runtime`` — :class:`OnnxPolicy`, inference on onnxruntime without torch;
- ``onnx_export`` — export to ONNX (needs torch); ``onnx_cache`` — which export runs a checkpoint.

What is re-exported here plans without importing torch; training needs ``network``, ``losses``
and ``training`` from their modules.
"""

from .inference import PolicyPlan as PolicyPlan
from .inference import PolicyPlanner as PolicyPlanner
from .output import PolicyOutput as PolicyOutput
