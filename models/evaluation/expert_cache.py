"""Cached expert answers, so a study can evaluate many policies without planning again.

The expert's answer to a pair depends only on the terrain, the pair, its configuration, its
budget and its seed, never on the policies, so an evaluation of new checkpoints on the same pairs
can take the expert's row from an earlier run. The cache is one JSON file holding any number of
evaluations, each under a key that hashes exactly those inputs; a file made with other inputs
simply misses. Paths are stored at full precision (JSON floats round-trip exactly), so a cached
row equals the planned one. Writes are atomic (``terrains.atomic``).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from terrains.atomic import atomic_write_bytes
from terrains.elevation_map import ElevationMap
from terrains.errors import NoeError

from ..config import ExpertConfig
from ..path import PlannedPath
from .metrics import EvaluationPair, PairResult, result_for

FORMAT = "noe-expert-cache-1"
KEPT_EXTRAS = ("algorithm", "seed", "iterations", "first_solution_s", "cost")
"""The expert's plain extras worth keeping (its cost trace and verification object are not)."""


def cache_key(emap: ElevationMap, pairs: list[EvaluationPair], config: ExpertConfig, time_s: float,
              seed: int) -> str:
    """Hash of everything the expert's answers depend on."""
    from terrains import terrain_id

    expert = asdict(config)
    del expert["vehicle"]  # a name: the answers depend on the limits, which are all here
    if expert["max_descent_rad"] is None:  # the climb limit's: the key of a cache made before the field stays
        del expert["max_descent_rad"]
    inputs = {"terrain": terrain_id(emap), "pairs": [[p.start.tolist(), p.goal.tolist()] for p in pairs],
              "expert": expert, "time_s": float(time_s), "seed": int(seed)}
    return hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest()[:16]


def _read(path: Path) -> dict[str, Any]:
    if not path.is_file():
        return {"format": FORMAT, "entries": {}}
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise NoeError(f"expert cache {path} is unreadable: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise NoeError(f"{path} is not a noe expert cache (format {FORMAT!r} expected)")
    return doc


def load_expert(path: Path, key: str, emap: ElevationMap, pairs: list[EvaluationPair],
                config: ExpertConfig) -> list[PairResult] | None:
    """The cached expert results under ``key``, measured again on ``emap``; None on a miss."""
    entry = _read(path)["entries"].get(key)
    if entry is None:
        return None
    if len(entry) != len(pairs):
        raise NoeError(f"expert cache {path} holds {len(entry)} answers under {key}, not {len(pairs)}")
    results = []
    for pair, raw in zip(pairs, entry, strict=True):
        plan = PlannedPath("expert", bool(raw["feasible"]), np.array(raw["positions"]).reshape(-1, 3),
                           np.array(raw["quaternions_wxyz"]).reshape(-1, 4), float(raw["planning_time_s"]),
                           raw["reason"], dict(raw["extras"]))
        results.append(result_for("expert", pair, plan, emap, config, 1000.0 * plan.planning_time_s))
    return results


def store_expert(path: Path, key: str, results: list[PairResult]) -> None:
    """Add (or replace) the expert's results under ``key``, keeping the other entries."""
    doc = _read(path)
    doc["entries"][key] = [{
        "feasible": bool(r.path.feasible), "positions": r.path.positions.tolist(),
        "quaternions_wxyz": r.path.quaternions_wxyz.tolist(), "planning_time_s": r.path.planning_time_s,
        "reason": r.path.reason,
        "extras": {k: r.path.extras[k] for k in KEPT_EXTRAS if isinstance(r.path.extras.get(k), (int, float, str))},
    } for r in results]
    atomic_write_bytes(path, json.dumps(doc).encode())
