"""The aim-shift study (``tests/bench/study_aim_shift.py``): its shifted policy plans the policy's own
waypoints, only higher, and the map guard lifts those less."""

from __future__ import annotations

import numpy as np

from models.evaluation.runs import run_closed_loop, sample_pairs
from models.policy.inference import PolicyPlanner
from models.policy.onnx_cache import SHIPPED_CHECKPOINTS
from terrains import default_terrain
from terrains.rendering import TerrainRenderer


def test_a_shifted_policy_flies_its_own_plans_higher_and_is_lifted_less(bench_module) -> None:
    study = bench_module("study_aim_shift")
    emap = default_terrain()
    policy = PolicyPlanner.load(SHIPPED_CHECKPOINTS / "ours.onnx")
    shifted = study.AimShifted(policy, 1.5)
    pairs = sample_pairs(emap, 3, 0, expert=policy.config.expert)
    with TerrainRenderer(emap, policy.config.camera) as renderer:
        _, plan, _ = policy.plan_to_goal(renderer, pairs[0].start, pairs[0].goal)
        _, higher, _ = shifted.plan_to_goal(renderer, pairs[0].start, pairs[0].goal)
        np.testing.assert_allclose(higher.modes[..., :2], plan.modes[..., :2])
        np.testing.assert_allclose(higher.modes[..., 2], plan.modes[..., 2] + 1.5)
        np.testing.assert_array_equal(higher.waypoints, higher.modes[plan.chosen])
        lifts = [np.mean([r.extras["mean_height_added_m"] for r in
                          run_closed_loop("ours", p, renderer, emap, pairs, policy.config.expert, "map")])
                 for p in (policy, shifted)]
    assert lifts[1] < lifts[0]
