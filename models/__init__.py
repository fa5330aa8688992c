"""models: the OMPL expert, the student policy, its data, training and evaluation.

Built on ``terrains``; knows nothing of zenoh, HTTP or the browser.
"""

from .collect import collect as collect
from .dataset import NoeDataset as NoeDataset
from .evaluation import EvaluationPair as EvaluationPair
from .evaluation import PairResult as PairResult
from .evaluation import RecedingHorizon as RecedingHorizon
from .evaluation import depth_error_m as depth_error_m
from .evaluation import dynamic_infeasible_share as dynamic_infeasible_share
from .evaluation import is_collision_free as is_collision_free
from .evaluation import sample_pairs as sample_pairs
from .inference import PolicyPlan as PolicyPlan
from .inference import PolicyPlanner as PolicyPlanner
from .onnx_export import OnnxPolicy as OnnxPolicy
from .onnx_export import export_onnx as export_onnx
from .path import PathMetrics as PathMetrics
from .path import PlannedPath as PlannedPath
from .path import Waypoint as Waypoint
from .path import json_safe as json_safe
from .path import path_metrics as path_metrics
from .policy_output import PolicyOutput as PolicyOutput
from .reproduce import ReproduceSettings as ReproduceSettings
from .reproduce import reproduce as reproduce
from .results import evaluate_to_dir as evaluate_to_dir
from .samples import PathSample as PathSample
from .samples import sample_from_path as sample_from_path
from .samples import samples_of_path as samples_of_path
from .verification import PathVerification as PathVerification
from .verification import verify_path as verify_path
