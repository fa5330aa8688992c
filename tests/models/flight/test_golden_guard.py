"""The guarded paths of 200 real plans flown again: equal within 1e-6 m of the stored ones.

    PYTHONPATH=$PWD .venv/bin/python tests/models/flight/test_golden_guard.py   # writes golden_guard.npz

The inputs are real: 200 seeded start/goal pairs 50-100 m apart on a 300 m crop of the default
terrain, each planned by the shipped ``ours`` (onnxruntime, the real renderer). Each pair is flown
as one plan (``single``) under the map and the onboard guard; the first ``ROLLOUT_PAIRS`` also as
rollouts to the goal under both. Every plan the policy made is stored (in the rounded form the
guards were then given), and so is every committed path and what the guard reported. The tests
fly the stored plans again through :class:`models.flight.Rollout` (:func:`replay`, no renderer or
network) and compare: a change that makes the guard, the flyable step or the verification faster
must fly them the same. Regenerate only from code whose guarded paths are known to be right.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from terrains import ElevationLayers

ROOT = Path(__file__).resolve().parents[3]
GOLDEN = Path(__file__).with_name("golden_guard.npz")
CROP = (420, 420, 301)
"""(x0, y0, nodes): the crop of the default terrain, south-west corner and size in 1 m nodes."""
PAIRS = 200
ROLLOUT_PAIRS = 30
GUARDS = ("map", "onboard")
SEED = 38
REPAIR_FIELDS = ("plans", "plans_changed", "waypoints_lifted", "waypoints_lowered", "modes_switched",
                 "waypoints_dropped", "flown_m", "height_added_m2", "max_height_added_m", "max_height_removed_m")


def terrain() -> Any:
    """The crop of the default terrain the pairs lie on."""
    from terrains import ElevationMap, default_terrain

    x0, y0, n = CROP
    full = default_terrain()
    return ElevationMap(full.elevations[y0 : y0 + n, x0 : x0 + n], full.resolution_m)


def pairs(emap: Any, layers: Any) -> tuple[np.ndarray, np.ndarray]:
    """(starts, goals), each (PAIRS, 3), halfway between the layers, 10 m inside the crop."""
    rng = np.random.default_rng(SEED)
    lo, hi = 10.0, emap.size_m[0] - 10.0
    starts, goals = [], []
    while len(starts) < PAIRS:
        start = rng.uniform(lo, hi, 2)
        angle, dist = rng.uniform(-np.pi, np.pi), rng.uniform(50.0, 100.0)
        goal = start + dist * np.array([math.cos(angle), math.sin(angle)])
        if lo <= goal.min() and goal.max() <= hi:
            starts.append(np.append(start, layers.middle(*start)))
            goals.append(np.append(goal, layers.middle(*goal)))
    return np.asarray(starts), np.asarray(goals)


@dataclass(frozen=True)
class Run:
    """One request flown: pair, guard, single or rollout."""

    pair: int
    guard: str
    single: bool


def runs() -> list[Run]:
    out = [Run(i, g, True) for i in range(PAIRS) for g in GUARDS]
    return out + [Run(i, g, False) for i in range(ROLLOUT_PAIRS) for g in GUARDS]


def fly(run: Run, plans: Any, emap: Any, layers: Any, expert: Any, fov_deg: float,
        starts: np.ndarray, goals: np.ndarray) -> Any:
    """``run`` flown with ``plans(position, goal, call)`` giving its plans in turn; its RolloutResult."""
    from models.flight import Rollout

    calls = iter(range(10**6))

    def plan_at(position: np.ndarray, goal: np.ndarray) -> tuple[Any, Any, Any, float]:
        return None, plans(position, goal, next(calls)), None, 0.0

    rollout = Rollout(plan_at, emap, expert, guard=run.guard, layers=layers, fov_deg=fov_deg, name="ours")
    return rollout.run(starts[run.pair], goals[run.pair], single=run.single)


def outcome(result: Any) -> dict[str, Any]:
    """What the golden file keeps of one rollout: the path, its verdicts and the repairs."""
    repairs = result.repairs
    check = result.check
    return {
        "positions": result.path.positions,
        "flags": np.array([result.path.feasible, result.reached_goal, check is not None and check.safe,
                           check is not None and check.between_layers]),
        "steps": len(result.steps),
        "repairs": np.array([float(getattr(repairs, f)) for f in REPAIR_FIELDS]),
    }


PLAN_FIELDS = ("modes", "costs", "chosen", "elevations", "log_depth")


def plan_of(record: dict[str, Any]) -> Any:
    """A stored plan (:func:`stored_form`) as the policy's :class:`PolicyPlan`."""
    from models.policy.inference import PolicyPlan

    modes = np.asarray(record["modes"], dtype=np.float64)
    chosen = int(record["chosen"])
    return PolicyPlan(modes[chosen], modes, np.asarray(record["costs"], dtype=np.float64), chosen,
                      np.asarray(record["elevations"], dtype=np.float64),
                      np.asarray(record["log_depth"], dtype=np.float32) / np.float32(255), 0.0,
                      float(record["log_depth_scale"]))


def stored_plan(golden: Any, index: int) -> Any:
    """Plan ``index`` of the golden file."""
    return plan_of({k: golden[k][index] for k in PLAN_FIELDS} | {"log_depth_scale": golden["log_depth_scale"]})


def stored_form(plan: Any) -> dict[str, Any]:
    """A policy plan as it is stored: float32 modes, costs and elevations, the log depth to 1/255."""
    return {"modes": plan.modes.astype(np.float32), "costs": plan.costs.astype(np.float32), "chosen": plan.chosen,
            "elevations": plan.elevations.astype(np.float32),
            "log_depth": np.clip(np.rint(plan.log_depth * 255), 0, 255).astype(np.uint8),
            "log_depth_scale": plan.log_depth_scale}


def replay(golden: Any, emap: Any, layers: Any, expert: Any) -> list[dict[str, Any]]:
    """Every stored run flown again from its stored plans."""
    starts, goals, fov = golden["starts"], golden["goals"], float(golden["fov_deg"])
    offsets, index = golden["run_plan_offsets"], golden["run_plans"]
    out = []
    for r, run in enumerate(runs()):
        mine = index[offsets[r] : offsets[r + 1]]
        result = fly(run, lambda p, g, k, mine=mine: stored_plan(golden, int(mine[k])), emap, layers, expert, fov,
                     starts, goals)
        out.append(outcome(result))
    return out


def generate() -> None:
    """Plan every pair with the shipped ``ours``, fly every run, and write :data:`GOLDEN`."""
    from models.policy.inference import PolicyPlanner
    from terrains.rendering import TerrainRenderer

    emap = terrain()
    policy = PolicyPlanner.load(ROOT / "models" / "checkpoints" / "ours.pt")
    expert = policy.config.expert
    assert expert == expert_config({"preset": policy.config.preset})
    layers = ElevationLayers.build(emap, expert.min_clearance_m, expert.max_clearance_m, expert.clearance_mode)
    starts, goals = pairs(emap, layers)
    stored: list[dict[str, Any]] = []
    first: dict[int, int] = {}
    run_plans: list[list[int]] = []

    with TerrainRenderer(emap, policy.config.camera) as renderer:
        def plan_now(position: np.ndarray, goal: np.ndarray) -> int:
            stored.append(stored_form(policy.plan_to_goal(renderer, position, goal)[1]))
            return len(stored) - 1

        outcomes = []
        for run in runs():
            mine: list[int] = []

            def plans(position: np.ndarray, goal: np.ndarray, call: int, run: Run = run, mine: list[int] = mine) -> Any:
                if call == 0:  # every run of a pair starts with the same plan
                    if run.pair not in first:
                        first[run.pair] = plan_now(position, goal)
                    mine.append(first[run.pair])
                else:
                    mine.append(plan_now(position, goal))
                return plan_of(stored[mine[-1]])

            outcomes.append(outcome(fly(run, plans, emap, layers, expert, policy.config.camera.fov_deg,
                                        starts, goals)))
            run_plans.append(mine)
            print(f"{run}: {len(mine)} plans, {len(outcomes[-1]['positions'])} points", file=sys.stderr)

    golden = {
        "starts": starts, "goals": goals, "fov_deg": policy.config.camera.fov_deg, "preset": policy.config.preset,
        **{k: np.stack([p[k] for p in stored]) for k in PLAN_FIELDS},
        "log_depth_scale": stored[0]["log_depth_scale"],
        "run_plans": np.concatenate([np.asarray(m, dtype=np.int32) for m in run_plans]),
        "run_plan_offsets": np.cumsum([0] + [len(m) for m in run_plans]),
        **pack(outcomes),
    }
    np.savez_compressed(GOLDEN, **golden)
    again = replay(np.load(GOLDEN), emap, layers, expert)  # the stored plans fly the stored paths
    for a, b in zip(again, outcomes, strict=True):
        assert np.array_equal(a["positions"], b["positions"]), "replay differs from the recorded flight"
    decoded = unpack(np.load(GOLDEN))
    for a, b in zip(decoded, outcomes, strict=True):
        assert np.abs(a - b["positions"]).max() <= QUANTUM_M / 2 + 1e-9
    print(f"wrote {GOLDEN} ({GOLDEN.stat().st_size / 1e6:.2f} MB, {len(stored)} plans)", file=sys.stderr)


QUANTUM_M = 1e-7
"""Positions are stored to this (rounded): the golden paths are today's within half of it."""


def pack(outcomes: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    """Outcomes as flat arrays; the paths as second differences of their positions in
    :data:`QUANTUM_M` units (small integers along a smooth curve, so they compress)."""
    codes = []
    for o in outcomes:
        q = np.rint(o["positions"] / QUANTUM_M).astype(np.int64)
        d1 = np.vstack([q[:1], np.diff(q, axis=0)])
        codes.append(np.vstack([d1[:2], np.diff(d1[1:], axis=0)]))
    return {
        "position_codes": np.ascontiguousarray(np.concatenate(codes).T),
        "position_offsets": np.cumsum([0] + [len(o["positions"]) for o in outcomes]),
        "flags": np.stack([o["flags"] for o in outcomes]),
        "steps": np.array([o["steps"] for o in outcomes]),
        "repairs": np.stack([o["repairs"] for o in outcomes]),
    }


def unpack(golden: Any) -> list[np.ndarray]:
    """The stored paths, each (T, 3), to :data:`QUANTUM_M`."""
    codes, offsets = golden["position_codes"].T, golden["position_offsets"]
    out = []
    for a, b in zip(offsets[:-1], offsets[1:], strict=True):
        d = codes[a:b]
        d1 = np.vstack([d[:1], np.cumsum(d[1:], axis=0)])
        out.append(np.cumsum(d1, axis=0) * QUANTUM_M)
    return out


def expert_config(golden: Any) -> Any:
    """The expert configuration the runs were flown with (the preset of the shipped ``ours``)."""
    from models.config import PRESETS

    return PRESETS[str(golden["preset"])].expert


TOLERANCE_M = 1e-6 - QUANTUM_M / 2
"""1e-6 m of the path the golden file was made from (it is stored rounded to ``QUANTUM_M``)."""
COUNTS = [i for i, f in enumerate(REPAIR_FIELDS) if not f.endswith("_m") and not f.endswith("_m2")]


@pytest.fixture(scope="module")
def stored():
    return np.load(GOLDEN)


@pytest.fixture(scope="module")
def flown(stored) -> list[dict]:
    emap = terrain()
    expert = expert_config(stored)
    layers = ElevationLayers.build(emap, expert.min_clearance_m, expert.max_clearance_m, expert.clearance_mode)
    return replay(stored, emap, layers, expert)


@pytest.mark.parametrize("single", [True, False], ids=["single", "rollout"])
@pytest.mark.parametrize("guard", GUARDS)
def test_guarded_paths_equal_the_stored_ones(stored, flown, guard: str, single: bool) -> None:
    paths = unpack(stored)
    chosen = [r for r, run in enumerate(runs()) if run.guard == guard and run.single == single]
    assert len(chosen) == (PAIRS if single else ROLLOUT_PAIRS)
    for r in chosen:
        now, then = flown[r], paths[r]
        assert now["positions"].shape == then.shape, f"run {runs()[r]}: {len(now['positions'])} points"
        np.testing.assert_allclose(now["positions"], then, rtol=0, atol=TOLERANCE_M, err_msg=str(runs()[r]))
        np.testing.assert_array_equal(now["flags"], stored["flags"][r])
        assert now["steps"] == stored["steps"][r]
        np.testing.assert_array_equal(now["repairs"][COUNTS], stored["repairs"][r][COUNTS])
        np.testing.assert_allclose(now["repairs"], stored["repairs"][r], rtol=0, atol=1e-4)  # 1e-6 m over 100 m


def test_the_stored_runs_are_varied(stored) -> None:
    """The set is worth comparing on: the guards changed most plans, some rollouts reached the goal."""
    single = np.array([run.single for run in runs()])
    changed = stored["repairs"][:, REPAIR_FIELDS.index("plans_changed")] > 0
    assert changed[single].mean() > 0.5
    assert stored["flags"][~single, 1].any() and (stored["steps"][~single] > 1).all()


if __name__ == "__main__":
    os.environ.setdefault("MUJOCO_GL", "egl")
    generate()
