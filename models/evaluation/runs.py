"""Running the evaluation (paper Section 4.6): the seeded start/goal pairs, the expert and the policies on them.

Protocol, as the paper describes it (docs/evaluation.md):

- Pairs are seeded, start and goal 50–100 m apart horizontally, both inside the terrain's *unseen*
  part (``terrains.TerrainSplit``) and at least ``margin_m`` from the map's edge, each at the middle
  of the two elevation layers. The same pairs go to every planner.
- A policy plans once from renders at the start pose, camera yawed to face the goal, roll = pitch = 0,
  heading = goal - start (``PolicyPlanner.plan_to_goal``); its path is the start followed by the
  chosen mode's waypoints. The expert plans the same pairs with the same budget.
- *Closed loop* (``--receding-horizon``, not the paper's): the rollout of ``models.flight`` that the
  server flies — plan, guard, fly 30 m, re-plan, until the goal — once per guard (``none``,
  ``onboard``, ``map``), so the table shows what each guard buys and costs.
- A vehicle that is a policy's training world with every length times k (``--vehicle paper-x22``)
  gets the policy flown in that world's frame, on the terrain divided by k, and its paths back
  times k: every answer is judged at true size against the vehicle's own limits.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable
from functools import partial
from typing import TYPE_CHECKING

import numpy as np

from terrains.elevation_map import ElevationMap
from terrains.errors import NoeError, Refusal

from ..config import ExpertConfig
from ..flight.scaled import frame_limits, scaled_images, scaled_path, scaled_plan, scaled_result, unscaled
from ..path import PlannedPath, Waypoint
from .metrics import EvaluationPair, PairResult, depth_metrics, result_for

if TYPE_CHECKING:
    from terrains.rendering import TerrainRenderer

    from ..config import NoeConfig
    from ..flight import GuardName, OnboardCalibration, RolloutConfig
    from ..policy.inference import PolicyPlan, PolicyPlanner
    from ..vehicle import VehicleProfile


PAIR_MARGIN_M = 10.0
"""How far the pairs keep from the map's edge and the training quarter, for the paper's vehicle."""


def pair_margin_m(vehicle: VehicleProfile | None) -> float:
    """:data:`PAIR_MARGIN_M` in the vehicle's lengths (times its turn radius over the paper's), so that
    a larger vehicle's pairs, and the loiters it backs up to, stay as far inside the map; the paper's
    without one."""
    from ..vehicle import PAPER

    return PAIR_MARGIN_M if vehicle is None else PAIR_MARGIN_M * (vehicle.turn_radius_m / PAPER.turn_radius_m)


def sample_pairs(emap: ElevationMap, n: int, seed: int, *, min_distance_m: float = 50.0,
                 max_distance_m: float = 100.0, margin_m: float = PAIR_MARGIN_M,
                 expert: ExpertConfig | None = None, observers: int = 0) -> list[EvaluationPair]:
    """``n`` seeded start/goal pairs inside the unseen part of the terrain.

    Starts are drawn from the unseen region shrunk by ``margin_m`` (off the map's edge and the
    training quarter), goals at a uniform distance and bearing from them; a goal outside that
    region is drawn again. Each pair gets ``observers`` observers (:mod:`models.evaluation.exposure_study`)
    from a random stream of its own, so the pairs are the same with or without them.
    """
    from terrains.layers import ElevationLayers
    from terrains.regions import TerrainSplit

    from .exposure_study import seed_observers

    if n < 1:
        raise NoeError(f"need at least one pair, got {n}")
    if not 0 < min_distance_m <= max_distance_m:
        raise NoeError(f"need 0 < min distance <= max distance, got {min_distance_m} and {max_distance_m}")
    expert = expert or ExpertConfig()
    unseen = TerrainSplit.of(emap, margin_m=margin_m).unseen
    layers = ElevationLayers.build(emap, expert.min_clearance_m, expert.max_clearance_m,
                                   mode=expert.clearance_mode)
    rng = np.random.default_rng(seed)
    pairs: list[EvaluationPair] = []
    for _ in range(2000 * n):
        start_xy = unseen.sample(rng, 1)[0]
        bearing = rng.uniform(-np.pi, np.pi)
        distance = rng.uniform(min_distance_m, max_distance_m)
        goal_xy = start_xy + distance * np.array([np.cos(bearing), np.sin(bearing)])
        if not unseen.contains(*goal_xy):
            continue
        ends = np.stack([start_xy, goal_xy])
        z = np.asarray(layers.middle(ends[:, 0], ends[:, 1]), dtype=np.float64)
        watch = seed_observers(emap, ends.mean(axis=0), np.random.default_rng([seed, len(pairs)]), n=observers)
        pairs.append(EvaluationPair(len(pairs), np.append(start_xy, z[0]), np.append(goal_xy, z[1]), watch))
        if len(pairs) == n:
            return pairs
    sx, sy = emap.size_m
    raise NoeError(f"could only place {len(pairs)} of {n} pairs {min_distance_m:g}-{max_distance_m:g} m apart "
                   f"in the unseen part of a {sx:g} x {sy:g} m terrain; use a larger terrain")


def machine_cores() -> int:
    """CPU cores this process may run on (its affinity mask where the OS has one): the default number
    of processes for the expert's pairs, which are independent and take their whole budget each."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


def run_expert(emap: ElevationMap, pairs: list[EvaluationPair], config: ExpertConfig, *, time_s: float,
               seed: int = 0, iterations: int | None = None, workers: int = 1, cluster: str | None = None,
               progress: Callable[[], object] | None = None) -> list[PairResult]:
    """The expert on every pair, ``time_s`` seconds (or ``iterations`` RRT* iterations) each.

    Its 'inference' time is its planning time. Pair ``k`` is planned with OMPL seed ``seed + k``
    wherever it runs: in this process, on a local Dask cluster of ``workers`` processes, or on the
    cluster at ``cluster`` (a pair per task), so with ``iterations`` the results do not depend on
    where, or on how many workers, they were planned.
    """
    results: dict[int, PairResult] = {}

    def keep(path: PlannedPath, index: int) -> None:
        pair = pairs[index]
        results[index] = result_for("expert", pair, path, emap, config, 1000.0 * path.planning_time_s)
        if progress is not None:
            progress()

    if workers == 1 and cluster is None:
        expert = ExpertPairs(emap, config, pairs, time_s, seed, iterations)
        for index in range(len(pairs)):
            keep(expert.plan(index), index)
    else:
        from ..cluster import WorkerRun, open_cluster, run_tasks

        recipe = partial(ExpertPairs, emap, config, pairs, time_s, seed, iterations)
        run = WorkerRun(f"noe-expert-{uuid.uuid4().hex[:8]}", recipe)
        with open_cluster(workers=workers, address=cluster) as client:
            for index, path in run_tasks(client, run, _expert_task, range(len(pairs))):
                keep(path, index)
    return [results[index] for index in range(len(pairs))]


class ExpertPairs:
    """The expert and the evaluation pairs it plans, one worker's state (built once per worker)."""

    def __init__(self, emap: ElevationMap, config: ExpertConfig, pairs: list[EvaluationPair], time_s: float,
                 seed: int, iterations: int | None) -> None:
        from ..expert.planner import ExpertPlanner

        self.planner = ExpertPlanner(emap, config)
        self.pairs, self.time_s, self.seed, self.iterations = pairs, time_s, seed, iterations

    def plan(self, index: int) -> PlannedPath:
        pair = self.pairs[index]
        return self.planner.plan(Waypoint(*pair.start[:3]), Waypoint(*pair.goal[:3]), time_s=self.time_s,
                                 seed=self.seed + pair.index, iterations=self.iterations)


def _expert_task(run: str, index: int) -> tuple[int, PlannedPath]:
    """One evaluation pair planned on a cluster worker."""
    from ..cluster import run_state

    expert: ExpertPairs = run_state(run)
    return index, expert.plan(index)


def run_policy(name: str, policy: PolicyPlanner, renderer: TerrainRenderer, emap: ElevationMap,
               pairs: list[EvaluationPair], expert: ExpertConfig, *, k: float = 1.0,
               progress: Callable[[], object] | None = None) -> list[PairResult]:
    """A policy on every pair: one plan from the start, the paper's protocol (Table 1).

    ``renderer`` renders the terrain the policy plans on: ``emap``, or for a vehicle that is the
    policy's world with every length times ``k``, ``emap`` divided by k (``models.vehicle.scaled_terrain``),
    where it plans from the pair divided by k and its plan, depth included, comes back times k. Each
    answer is judged on ``emap`` against ``expert``, the vehicle's limits."""
    cfg = policy.config
    policy.plan_to_goal(renderer, pairs[0].start / k, pairs[0].goal / k)  # warm-up, not timed
    results = []
    for pair in pairs:
        path, plan, images = policy.plan_to_goal(renderer, pair.start / k, pair.goal / k)
        if not unscaled(k):
            path, plan, images = scaled_path(path, k), scaled_plan(plan, k), scaled_images(images, k)
        depth = depth_metrics(plan.log_depth, images.depth_m, log_depth_scale=cfg.data.log_depth_scale,
                              max_depth_m=cfg.camera.max_depth_m * k)
        images_pair = (np.asarray(images.depth_m), np.asarray(plan.log_depth))
        results.append(result_for(name, pair, path, emap, expert, plan.inference_ms, depth, images_pair,
                                  chosen_mode=int(plan.chosen)))
        if progress is not None:
            progress()
    return results


def policy_plan_at(policy: PolicyPlanner, renderer: TerrainRenderer
                   ) -> Callable[[np.ndarray, np.ndarray], tuple[PlannedPath, PolicyPlan, object, float]]:
    """A rollout's ``plan_at``: the policy's one plan at a position, facing the goal, rendered here."""
    return lambda position, goal: (*policy.plan_to_goal(renderer, position, goal), 0.0)


def policy_scale(name: str, config: NoeConfig, vehicle: VehicleProfile | None) -> float:
    """k at which policy ``name`` (its checkpoint's ``config``) flies ``vehicle``: 1 without one, else
    ``models.vehicle.world_scale`` of its training world; a vehicle that is not that world scaled is
    a one-line error saying what differs."""
    from ..vehicle import VehicleError, training_world, world_scale

    if vehicle is None:
        return 1.0
    k = world_scale(training_world(config), vehicle)
    if isinstance(k, Refusal):
        raise VehicleError(f"policy {name!r} cannot fly vehicle {vehicle.name!r}: {k.reason}; evaluate the expert "
                           "alone (no --policy) or give checkpoints trained for it")
    return k


def policy_frame(policy: PolicyPlanner, renderer: TerrainRenderer, emap: ElevationMap, limits: ExpertConfig,
                 k: float) -> tuple[ElevationMap, ExpertConfig]:
    """The terrain and limits a policy's rollout plans with: ``emap`` and the vehicle's ``limits`` at
    k = 1; else the renderer's terrain (``emap`` divided by k) and the policy's training world with
    the vehicle's turn radius divided by k (``models.flight.scaled.frame_limits``)."""
    if unscaled(k):
        return emap, limits
    return renderer.emap, frame_limits(policy.config.expert, limits, k)


def run_closed_loop(name: str, policy: PolicyPlanner, renderer: TerrainRenderer, emap: ElevationMap,
                    pairs: list[EvaluationPair], expert: ExpertConfig, guard: GuardName, *,
                    config: RolloutConfig | None = None, k: float = 1.0,
                    calibration: OnboardCalibration | None = None,
                    progress: Callable[[], object] | None = None) -> list[PairResult]:
    """A policy flown closed loop on every pair: the receding-horizon rollout of ``models.flight``
    (the server's), with ``guard`` (the onboard one with ``calibration``, default the shipped); with
    ``k`` (:func:`run_policy`) the whole rollout runs in the policy's frame (:func:`policy_frame`;
    ``config``'s lengths are the frame's) and comes back times k
    (``models.flight.scaled.scaled_result``), judged on ``emap`` against ``expert``."""
    from ..flight import Rollout

    frame, limits = policy_frame(policy, renderer, emap, expert, k)
    rollout = Rollout(policy_plan_at(policy, renderer), frame, limits, guard=guard, config=config,
                      fov_deg=policy.config.camera.fov_deg, name=name, calibration=calibration)
    results = []
    for pair in pairs:
        done = rollout.run(pair.start / k, pair.goal / k)
        if not unscaled(k):
            done = scaled_result(done, k)
        times = [s.plan.inference_ms for s in done.steps if s.plan is not None] or [float("nan")]
        repairs = done.repairs
        results.append(result_for(
            name, pair, done.path, emap, expert, float(np.mean(times)), guard=guard,
            reached_goal=done.reached_goal, plans=done.plans, plans_changed=repairs.plans_changed,
            mean_height_added_m=repairs.mean_height_added_m, max_height_added_m=repairs.max_height_added_m))
        if progress is not None:
            progress()
    return results
