"""Evaluation (paper Section 4.6): Table 1 and the pipeline that reproduces it.

- ``metrics`` — what is measured of one answer to one pair;
- ``runs`` — the seeded pairs, the expert and policies run on them (one plan, or closed loop);
- ``results`` — per-planner summaries, ``results.json`` and ``results.md``;
- ``figures`` — paths over the map, altitude profiles, depth;
- ``reproduce`` — ``noe reproduce``: terrain, collection, training and evaluation, resumable.
"""

from .metrics import EvaluationPair as EvaluationPair
from .metrics import PairResult as PairResult
from .results import evaluate_to_dir as evaluate_to_dir
from .runs import run_closed_loop as run_closed_loop
from .runs import sample_pairs as sample_pairs
