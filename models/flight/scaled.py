"""A policy flown through a scaled world: planned in the frame it was trained in, flown at true size.

A vehicle that is a policy's training world with every length times k (``models.vehicle.world_scale``)
flies the policy in that world's frame, over the terrain divided by k (``scaled_terrain``): each plan
step (render, policy, guard, flyable curves, commit) is made there from the pose divided by k, and
comes back multiplied by k. Everything else stays at true size with the vehicle's own limits:

- a plan's answer (:func:`scaled_result`) is checked again at true scale by whoever sends it;
- a flight (:func:`flight_proposer`) flies each step with the vehicle model, in the true wind, and
  its gatekeeper judges each step by the independent check at true size, the tube and a backup loiter
  at the vehicle's own radius: the frame only proposes.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from terrains.elevation_map import ElevationMap
from terrains.errors import Refusal
from terrains.layers import ElevationLayers

from ..config import ExpertConfig
from ..expert.verification import verify_path
from ..path import PlannedPath
from .closed_loop import Candidate, GiveUp, Proposer, rollout_proposer
from .guard import Repairs
from .rollout import Rollout, RolloutResult, RolloutStep

if TYPE_CHECKING:
    from terrains.rendering import CameraImages

    from ..policy.inference import PolicyPlan


def in_frame(reason: str, k: float) -> str:
    """A reason the frame gave, marked as measured in its metres."""
    return f"{reason} (in the policy's frame: metres of 1/{k:.4g} scale)" if reason else ""


def frame_limits(world: ExpertConfig, flown: ExpertConfig, k: float) -> ExpertConfig:
    """The limits a step is planned with in the frame: the world's, with the turn radius the vehicle
    plans at (``flown``'s, grown for the wind by ``planning_limits``) divided by k."""
    return replace(world, turn_radius_m=flown.turn_radius_m / k)


def scaled_step(step: RolloutStep, k: float) -> RolloutStep:
    """A rollout step of the policy's frame in true metres (its check stays the frame's own)."""
    plan = step.plan if step.plan is None else scaled_plan(step.plan, k)
    images = step.images if step.images is None else scaled_images(step.images, k)
    return replace(step, positions=step.positions * k, raw=step.raw * k, plan=plan, images=images,
                   repairs=scaled_repairs(step.repairs, k))


def scaled_plan(plan: PolicyPlan, k: float) -> PolicyPlan:
    """A policy's forward pass of the frame in true metres: its waypoints, modes, elevations and depth."""
    return replace(plan, waypoints=plan.waypoints * k, modes=plan.modes * k, elevations=plan.elevations * k,
                   log_depth=plan.log_depth + math.log(k) / plan.log_depth_scale)


def scaled_images(images: CameraImages, k: float) -> CameraImages:
    """Renders of the frame with their depth in true metres (the colours are what the policy saw)."""
    return replace(images, depth_m=images.depth_m * k)


def scaled_path(path: PlannedPath, k: float) -> PlannedPath:
    """A path of the frame in true metres; a reason it gives keeps the frame's metres and says so."""
    return replace(path, positions=path.positions * k, reason=in_frame(path.reason, k))


def scaled_repairs(repairs: Repairs, k: float) -> Repairs:
    return replace(repairs, flown_m=repairs.flown_m * k, height_added_m2=repairs.height_added_m2 * k * k,
                   max_height_added_m=repairs.max_height_added_m * k,
                   max_height_removed_m=repairs.max_height_removed_m * k)


def scaled_result(result: RolloutResult, k: float) -> RolloutResult:
    """A rollout of the policy's frame in true metres, to be checked again at true scale (``check`` None).
    A reason it gives keeps the frame's metres and says so."""
    return RolloutResult(scaled_path(result.path, k), result.raw * k, [scaled_step(s, k) for s in result.steps],
                         result.reached_goal, scaled_repairs(result.repairs, k), None)


def flight_proposer(rollout: Rollout, start: np.ndarray, goal: np.ndarray, k: float, emap: ElevationMap,
                    layers: ElevationLayers, vehicle: ExpertConfig) -> Proposer:
    """The candidates of a policy's rollout for a flight from ``start`` to ``goal`` over ``emap``: the
    rollout's own (``rollout_proposer``) when k is 1; else ``rollout`` flies the terrain divided by k
    and is asked at the true pose divided by k, and each candidate comes back multiplied by k,
    checked again over ``emap`` against ``vehicle``'s own limits and band (``layers``); the rollout
    step it carries gets that check too."""
    if unscaled(k):
        return rollout_proposer(rollout, start, goal)
    propose = rollout_proposer(rollout, np.asarray(start) / k, np.asarray(goal) / k)

    def propose_true(index: int, position: np.ndarray, yaw: float) -> Candidate | GiveUp | Refusal:
        got = propose(index, np.asarray(position, dtype=np.float64) / k, yaw)
        if isinstance(got, GiveUp):
            return GiveUp(in_frame(got.reason, k))
        if isinstance(got, Refusal):
            return Refusal(in_frame(got.reason, k))
        positions = got.positions * k
        positions[0] = position  # the believed pose itself, not its round trip through 1/k
        check = verify_path(positions, emap, vehicle, layers)
        step = got.plan
        if isinstance(step, RolloutStep):
            step = replace(scaled_step(step, k), positions=positions, check=check)
        return Candidate(positions, got.end_yaw, got.final, check, step)

    return propose_true


def unscaled(k: float) -> bool:
    """Whether a policy scale is 1: the policy flies on the true terrain itself."""
    return math.isclose(k, 1.0, rel_tol=1e-9)
