"""models: the OMPL expert, the student policy, its data, training and evaluation.

Built on ``terrains``; knows nothing of zenoh, HTTP or the browser. One subpackage per stage of
the pipeline, the shared vocabulary at the top:

- ``models.config`` — the frozen configuration dataclasses and the ``lite``/``paper`` presets;
- ``models.vehicle`` — vehicle profiles (``paper``, ``fixed-wing``, TOML files) and the expert config each implies;
- ``models.path`` — :class:`PlannedPath`, the one answer every planner gives, and its metrics;
- ``models.expert`` — the OMPL RRT* expert: planner, NOE objective, validity, verification;
- ``models.data`` — training samples, collection, the dataset, the contact sheet;
- ``models.policy`` — the network, losses, training, checkpoints, inference, ONNX;
- ``models.evaluation`` — metrics, evaluation runs, results, figures, ``noe reproduce``;
- ``models.cluster`` — collection and the expert's evaluation pairs on a Dask cluster, local or not.

Importing this package (or ``models.expert``, ``models.evaluation``) does not import torch.
"""

from .config import PRESETS as PRESETS
from .config import NoeConfig as NoeConfig
from .config import preset as preset
from .path import PathMetrics as PathMetrics
from .path import PlannedPath as PlannedPath
from .path import Waypoint as Waypoint
from .path import path_metrics as path_metrics
