"""Evaluation (paper Section 4.6): the metrics of Table 1, the start/goal pairs, and running planners.

Protocol, as the paper describes it and SPEC fixes it:

- Pairs are seeded, start and goal 50–100 m apart horizontally, both inside the terrain's *unseen*
  part (``terrains.TerrainSplit``) and at least ``margin_m`` from the map's edge, each at the middle
  of the two elevation layers. The same pairs go to every planner.
- A policy plans once from renders at the start pose, camera yawed to face the goal, roll = pitch = 0,
  heading = goal - start (``PolicyPlanner.plan_to_goal``); its path is the start followed by the
  chosen mode's waypoints. The expert plans the same pairs with the same budget.

Choices the paper leaves open (also in README):

- *Average path elevation* is the arc-length mean of the planned z (``models.path.path_metrics``),
  absolute as in the paper; the mean height above terrain is reported beside it because absolute z
  moves with the terrain's datum.
- *Collision-free* means a planned path whose smallest height above the terrain along a dense
  resampling is positive.
- *Dynamic feasibility* (the paper's stated limitation): the share of segments that climb or descend
  steeper than the Dubins airplane's max flight-path angle, or start a turn tighter than its minimum
  radius (the circle through a vertex and its two neighbours, in the horizontal plane).
- *Depth error* is the mean absolute error in metres, ``exp(10 * predicted) - depth``, over the
  pixels that see terrain (ground truth nearer than the far clip): sky pixels at the 1000 m clip would
  turn a 1 % log error into 10 m and swamp the terrain.
- *Receding horizon* (optional, not the paper's): re-plan with ``plan_to_goal`` from the last executed
  waypoint, flying ``execute_waypoints`` of each plan, until a plan passes within ``reach_m`` of the
  goal (that plan is flown up to its nearest point) or ``max_replans`` plans were made.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from terrains.elevation_map import ElevationMap
from terrains.errors import NoeError

from .config import ExpertConfig
from .path import PathMetrics, PlannedPath, Waypoint, path_metrics

if TYPE_CHECKING:
    from terrains.rendering import TerrainRenderer

    from .inference import PolicyPlan, PolicyPlanner


@dataclass(frozen=True)
class EvaluationPair:
    """One start/goal request of the evaluation, the same for every planner."""

    index: int
    """Position in the seeded sequence."""
    start: np.ndarray
    """(3,) world start, z at the middle of the elevation layers."""
    goal: np.ndarray
    """(3,) world goal, z at the middle of the elevation layers."""

    @property
    def distance_m(self) -> float:
        """Horizontal start-goal distance."""
        return float(np.hypot(*(self.goal[:2] - self.start[:2])))


@dataclass(frozen=True)
class PairResult:
    """One planner's answer to one pair, with the metrics Table 1 averages."""

    planner: str
    """Planner name (``expert`` or a policy's name)."""
    pair: EvaluationPair
    """The request."""
    path: PlannedPath
    """The answer."""
    metrics: PathMetrics
    """Length, mean z, mean height above ground, minimum clearance."""
    collision_free: bool
    """Planned and never below the terrain on the dense check."""
    dynamic_infeasible_share: float
    """Share of segments beyond the Dubins airplane's limits (NaN without a path)."""
    inference_ms: float
    """Policy forward pass, or the expert's planning time."""
    depth_error_m: float | None = None
    """Mean absolute depth error over terrain pixels at the start (policies only)."""
    depth_images: tuple[np.ndarray, np.ndarray] | None = None
    """(true depth in metres, predicted scaled log depth), each (H, W), at the start (policies only)."""
    extras: dict = field(default_factory=dict)
    """Mode-specific details (re-plans made, goal reached in receding-horizon mode)."""


# -- metrics -------------------------------------------------------------------------------


def is_collision_free(positions: np.ndarray, emap: ElevationMap) -> bool:
    """Whether a path exists and stays above the terrain everywhere along its dense resampling."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    return len(p) >= 2 and path_metrics(p, emap).min_clearance_m > 0.0


def dynamic_infeasible_share(positions: np.ndarray, turn_radius_m: float, max_climb_rad: float) -> float:
    """Share of segments steeper than ``max_climb_rad`` or turning tighter than ``turn_radius_m``.

    Segment i runs from vertex i to i + 1; its turn is the horizontal circle through vertices
    i - 1, i, i + 1 (the first segment has none). A relative tolerance of 1e-6 keeps arcs flown
    exactly at a limit (the expert's) feasible. Repeated points are dropped first.
    """
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    if len(p) >= 2:
        keep = np.concatenate([[True], np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-9])
        p = p[keep]
    if len(p) < 2:
        return float("nan")
    seg = np.diff(p, axis=0)
    horizontal = np.hypot(seg[:, 0], seg[:, 1])
    climb = np.arctan2(np.abs(seg[:, 2]), horizontal)
    bad = climb > max_climb_rad * (1 + 1e-6)
    if len(p) >= 3:
        bad[1:] |= turn_radius(p[:-2, :2], p[1:-1, :2], p[2:, :2]) < turn_radius_m * (1 - 1e-6)
    return float(bad.mean())


def turn_radius(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Radius of the circle through 2D points a, b, c (each (N, 2)); infinite when collinear."""
    ab = np.linalg.norm(b - a, axis=1)
    bc = np.linalg.norm(c - b, axis=1)
    ca = np.linalg.norm(a - c, axis=1)
    cross = np.abs((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        r = ab * bc * ca / (2.0 * cross)
    # A reversal (c back onto a, zero area) is the tightest turn of all, not a straight line.
    reversal = (cross <= 1e-12 * np.maximum(ab * bc, 1e-300)) & (ca < np.maximum(ab, bc))
    return np.where(reversal, 0.0, np.where(cross > 0, r, np.inf))


def depth_error_m(predicted_log_depth: np.ndarray, depth_m: np.ndarray, *, log_depth_scale: float,
                  max_depth_m: float) -> float:
    """Mean absolute depth error in metres over the pixels whose true depth is nearer than the far clip.

    ``predicted_log_depth`` is the network's output, ``log(depth) / log_depth_scale`` (H, W).
    """
    pred = np.exp(np.asarray(predicted_log_depth, dtype=np.float64) * log_depth_scale)
    truth = np.asarray(depth_m, dtype=np.float64)
    if pred.shape != truth.shape:
        raise NoeError(f"predicted depth {pred.shape} and ground truth {truth.shape} differ in shape")
    terrain = truth < max_depth_m * (1 - 1e-6)
    if not terrain.any():
        return float("nan")
    return float(np.abs(np.minimum(pred, max_depth_m) - truth)[terrain].mean())


def result_for(planner: str, pair: EvaluationPair, path: PlannedPath, emap: ElevationMap,
               expert: ExpertConfig, inference_ms: float, depth_error: float | None = None,
               depth_images: tuple[np.ndarray, np.ndarray] | None = None, **extras: object) -> PairResult:
    """Measure one answer."""
    has_path = path.feasible and len(path.positions) >= 2
    return PairResult(
        planner=planner,
        pair=pair,
        path=path,
        metrics=path.metrics(emap),
        collision_free=has_path and is_collision_free(path.positions, emap),
        dynamic_infeasible_share=(dynamic_infeasible_share(path.positions, expert.turn_radius_m,
                                                           expert.max_climb_rad)
                                  if has_path else float("nan")),
        inference_ms=inference_ms,
        depth_error_m=depth_error,
        depth_images=depth_images,
        extras=dict(extras),
    )


# -- pairs ---------------------------------------------------------------------------------


def sample_pairs(emap: ElevationMap, n: int, seed: int, *, min_distance_m: float = 50.0,
                 max_distance_m: float = 100.0, margin_m: float = 10.0,
                 expert: ExpertConfig | None = None) -> list[EvaluationPair]:
    """``n`` seeded start/goal pairs inside the unseen part of the terrain.

    Starts are drawn from the unseen region shrunk by ``margin_m`` (off the map's edge and the
    training quarter), goals at a uniform distance and bearing from them; a goal outside that
    region is drawn again.
    """
    from terrains.layers import ElevationLayers
    from terrains.regions import TerrainSplit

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
        pairs.append(EvaluationPair(len(pairs), np.append(start_xy, z[0]), np.append(goal_xy, z[1])))
        if len(pairs) == n:
            return pairs
    sx, sy = emap.size_m
    raise NoeError(f"could only place {len(pairs)} of {n} pairs {min_distance_m:g}-{max_distance_m:g} m apart "
                   f"in the unseen part of a {sx:g} x {sy:g} m terrain; use a larger terrain")


# -- running planners ----------------------------------------------------------------------


def run_expert(emap: ElevationMap, pairs: list[EvaluationPair], config: ExpertConfig, *, time_s: float,
               seed: int = 0, progress: Callable[[], object] | None = None) -> list[PairResult]:
    """The expert on every pair, ``time_s`` seconds each; its 'inference' time is its planning time."""
    from .expert import ExpertPlanner

    planner = ExpertPlanner(emap, config)
    results = []
    for pair in pairs:
        start = Waypoint(*pair.start[:3])
        goal = Waypoint(*pair.goal[:3])
        path = planner.plan(start, goal, time_s=time_s, seed=seed + pair.index)
        results.append(result_for("expert", pair, path, emap, config, 1000.0 * path.planning_time_s))
        if progress is not None:
            progress()
    return results


@dataclass(frozen=True)
class RecedingHorizon:
    """Re-plan along the way instead of flying one plan (off by default: not the paper's protocol)."""

    execute_waypoints: int = 3
    """Waypoints of each plan flown before re-planning."""
    reach_m: float = 5.0
    """A plan passing this close to the goal (horizontally) ends the flight."""
    max_replans: int = 20
    """Give up after this many plans."""

    def __post_init__(self) -> None:
        if self.execute_waypoints < 1 or self.max_replans < 1 or not self.reach_m > 0:
            raise NoeError(f"receding horizon needs positive settings, got {self}")


def run_policy(name: str, policy: PolicyPlanner, renderer: TerrainRenderer, emap: ElevationMap,
               pairs: list[EvaluationPair], expert: ExpertConfig, *,
               receding: RecedingHorizon | None = None,
               progress: Callable[[], object] | None = None) -> list[PairResult]:
    """A policy on every pair: one plan from the start (the paper's protocol) or receding horizon."""
    cfg = policy.config
    policy.plan_to_goal(renderer, pairs[0].start, pairs[0].goal)  # warm-up, not timed
    results = []
    for pair in pairs:
        path, plan, images = policy.plan_to_goal(renderer, pair.start, pair.goal)
        depth = depth_error_m(plan.log_depth, images.depth_m, log_depth_scale=cfg.data.log_depth_scale,
                              max_depth_m=cfg.camera.max_depth_m)
        extras: dict[str, object] = {"chosen_mode": int(plan.chosen)}
        times = [plan.inference_ms]
        if receding is not None:
            path, times, extras = fly_receding(name, policy, renderer, pair, receding, path, plan)
        images_pair = (np.asarray(images.depth_m), np.asarray(plan.log_depth))
        results.append(result_for(name, pair, path, emap, expert, float(np.mean(times)), depth, images_pair,
                                  **extras))
        if progress is not None:
            progress()
    return results


def fly_receding(name: str, policy: PolicyPlanner, renderer: TerrainRenderer, pair: EvaluationPair,
                 receding: RecedingHorizon, first_path: PlannedPath, first_plan: PolicyPlan
                 ) -> tuple[PlannedPath, list[float], dict[str, object]]:
    """Fly ``execute_waypoints`` of each plan and re-plan from there, until a plan reaches the goal.

    Returns the flown path (start, executed waypoints, the last plan up to its point nearest the
    goal), the inference time of every plan, and the re-plan count and whether the goal was reached.
    """
    from .inference import path_quaternions

    flown = [np.asarray(pair.start, dtype=np.float64)[None]]
    path, plan, times = first_path, first_plan, [first_plan.inference_ms]
    reached = False
    for replans in range(1, receding.max_replans + 1):
        waypoints = path.positions[1:]
        near = np.hypot(*(waypoints[:, :2] - pair.goal[:2]).T)
        if near.min() <= receding.reach_m:
            flown.append(waypoints[: int(np.argmin(near)) + 1])
            reached = True
            break
        flown.append(waypoints[: receding.execute_waypoints])
        if replans == receding.max_replans:
            break
        path, plan, _ = policy.plan_to_goal(renderer, flown[-1][-1], pair.goal)
        times.append(plan.inference_ms)
    positions = np.vstack(flown)
    quaternions = path_quaternions(positions, first_path.quaternions_wxyz[0])
    total = PlannedPath(name, True, positions, quaternions, float(sum(times)) / 1000.0,
                        extras={"receding_horizon": True})
    return total, times, {"replans": len(times), "reached_goal": reached}

