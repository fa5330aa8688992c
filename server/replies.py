"""Reply building: a planner's answer, the server's health and its terrain in their wire form.

Every plan reply is checked before it leaves the server: ``feasible`` is the independent dense
check's verdict on the path (inside the map, above the terrain, within the vehicle's limits) and
the planner's own (the expert's band, a rollout reaching its goal).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from models.config import ExpertConfig
from models.expert.verification import PathVerification, verify_path
from models.flight import Repairs, RolloutResult, RolloutStep
from models.path import PlannedPath
from terrains import ElevationLayers, ElevationMap, Observer, TerrainSplit
from terrains.geo import path_geo

from .images import encode_depth_png, encode_png
from .messages import (
    ExposureReply,
    GuardName,
    Health,
    Mode,
    PlanImages,
    Planner,
    PlanProgress,
    PlanRepairs,
    PlanReply,
    TerrainReply,
)
from .resolve import ResolvedPlan

if TYPE_CHECKING:
    from .vehicles import VehicleWorld

Progress = Callable[[PlanProgress], None]
"""Receives a policy rollout's progress after each plan (the zenoh transport publishes it)."""


class ReplyBuilder:
    """Builds the replies of one server: its terrain, its expert's limits, its id."""

    def __init__(self, emap: ElevationMap, terrain_id: str, expert_config: ExpertConfig, layers: ElevationLayers,
                 server_id: str) -> None:
        self.emap = emap
        self.terrain_id = terrain_id
        self.expert_config = expert_config
        self.layers = layers
        self.server_id = server_id
        self._terrain: TerrainReply | None = None
        self._terrain_lock = threading.Lock()

    def plan_reply(self, request_id: str, path: PlannedPath, observers: tuple[Observer, ...] = (),
                   check: PathVerification | None = None, world: VehicleWorld | None = None,
                   **extra: Any) -> PlanReply:
        """The wire form of a planner's answer, with its metrics (exposure to ``observers``) on this terrain.

        ``reason`` names the planner's failure, or the check's first one and where. ``check``: that
        verification of ``path``, where its planner already made it (a rollout's); ``world``: the
        vehicle the path is checked for (default: the server's own)."""
        expert, layers = (self.expert_config, self.layers) if world is None else (world.expert, world.layers)
        metrics = path.metrics(self.emap, observers)
        doc = path.to_json(self.emap, observers, metrics)
        mean_agl = metrics.mean_agl_m if np.isfinite(metrics.mean_agl_m) else None
        if observers:
            extra["exposure"] = ExposureReply(**doc["exposure"])
        feasible, reason, between = path.feasible and len(path.positions) >= 2, path.reason, None
        if len(path.positions) >= 2:
            check = check or verify_path(path.positions, self.emap, expert, layers)
            between = check.between_layers
            if not check.safe:
                feasible = False
                reason = reason or f"the path goes {check.unsafe_reason()}"
        elif feasible is False and not reason:
            reason = "no path"
        if self.emap.geo is not None and len(path.positions):
            placed, agl = path_geo(self.emap, path.positions)
            lonlat_alt = np.column_stack([np.round(placed[:, :2], 9), np.round(placed[:, 2], 6)])
            extra.update(waypoints_geo=lonlat_alt.tolist(), agl_m=np.round(agl, 6).tolist())
        return PlanReply(
            request_id=request_id, planner=cast(Planner, path.planner), feasible=feasible, waypoints=doc["waypoints"],
            length_m=doc["length_m"], mean_z_m=doc["mean_z_m"], min_clearance_m=doc["min_clearance_m"],
            planning_time_s=doc["planning_time_s"], reason=reason, mean_agl_m=mean_agl,
            quaternions_wxyz=np.round(path.quaternions_wxyz, 6).tolist(), server_id=self.server_id,
            between_layers=between, vehicle=expert.vehicle, **extra)

    def rollout_reply(self, request_id: str, result: RolloutResult, job: ResolvedPlan, *, depth_max_m: float,
                      world: VehicleWorld | None = None, policy_scale: float | None = None) -> PlanReply:
        """A policy's answer to ``job`` for ``world``'s vehicle: its rollout's path and what the rollout
        did; ``depth_max_m``: the far plane of the policy's cameras; ``policy_scale``: k of the scaled
        world it flew in (its result already in true metres)."""
        far_m = depth_max_m * (policy_scale or 1.0) if job.include_images else None
        extra = self.rollout_extras(result, job.mode, job.guard, images_far_m=far_m)
        return self.plan_reply(request_id, result.path, observers=job.observers, check=result.check, world=world,
                               policy_scale=policy_scale, **extra)

    def rollout_extras(self, result: RolloutResult, mode: Mode, guard: GuardName, *,
                       images_far_m: float | None = None) -> dict[str, Any]:
        """A policy reply's fields beyond the path: the first plan's modes, timings, guard, repairs, and
        with ``images_far_m`` its images, their depths scaled to that far plane in true metres."""
        extra: dict[str, Any] = {
            "mode": mode, "guard": guard, "reached_goal": result.reached_goal, "plans": result.plans,
            "repairs": wire_repairs(result.repairs), "raw_waypoints": np.round(result.raw, 6).tolist(),
            "render_ms": round(sum(s.render_ms for s in result.steps), 3),
            "inference_ms": round(sum(s.plan.inference_ms for s in result.steps if s.plan is not None), 3),
        }
        first = result.steps[0] if result.steps else None
        plan = None if first is None else first.plan
        if first is not None and plan is not None:
            extra.update(modes=np.asarray(plan.modes).tolist(),
                         mode_costs=np.asarray(plan.costs, dtype=np.float64).tolist(),
                         chosen_mode=plan.chosen if first.mode is None else first.mode)
            if images_far_m is not None:
                extra["images"] = self._images(first.images, plan, images_far_m)
        return extra

    def _images(self, images: Any, plan: Any, far: float) -> PlanImages:
        predicted = np.asarray(plan.depth_m, dtype=np.float64)
        return PlanImages(encode_png(images.rgb_forward), encode_png(images.rgb_tilted),
                          encode_depth_png(images.depth_m, far), encode_depth_png(predicted, far), far)

    def health(self, *, planners: list[Planner], missing: dict[str, str], prefix: str, flights_active: int,
               uptime_s: float, preset: str | None, router_connected: bool | None,
               vehicles: list[str] | None = None) -> Health:
        geo = self.emap.geo
        place: dict[str, Any] = {} if geo is None else {"crs": geo.crs_label,
                                                        "bounds_lonlat": list(geo.bounds_lonlat(self.emap.size_m))}
        return Health(version=_noe_version(), planners=planners, missing=missing, terrain_id=self.terrain_id,
                      terrain_size_m=list(self.emap.size_m), prefix=prefix, flights_active=flights_active,
                      uptime_s=round(uptime_s, 3), preset=preset, server_id=self.server_id,
                      router_connected=router_connected, vehicles=vehicles, **place)

    def terrain(self) -> TerrainReply:
        """The terrain reply, built once: compressing the grid takes about a second on the default map."""
        with self._terrain_lock:
            if self._terrain is None:
                split = TerrainSplit.of(self.emap)
                self._terrain = TerrainReply.of(self.emap, self.terrain_id, split.train.rects, split.unseen.rects)
            return self._terrain


def _noe_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("noe")
    except PackageNotFoundError:
        return "unknown"


def wire_repairs(repairs: Repairs) -> PlanRepairs:
    """``models.flight.Repairs`` in the wire form."""
    return PlanRepairs(
        repairs.plans, repairs.plans_changed, repairs.waypoints_lifted, repairs.waypoints_lowered,
        repairs.modes_switched, repairs.waypoints_dropped,
        round(repairs.mean_height_added_m, 4), round(repairs.max_height_added_m, 4),
        round(repairs.max_height_removed_m, 4))


def progress_reporter(request_id: str, job: ResolvedPlan, on_progress: Progress) -> Callable[[RolloutStep], None]:
    """Turns each rollout step into a :class:`PlanProgress` for ``on_progress``."""
    state = {"plans": 0, "flown": 0.0}

    def report(step: RolloutStep) -> None:
        length = float(np.linalg.norm(np.diff(step.positions, axis=0), axis=1).sum())
        state["plans"] += step.plan is not None
        state["flown"] += length
        end = step.positions[-1]
        thin = step.positions[:: max(1, int(len(step.positions) / max(length, 1.0)))]  # about one a metre
        on_progress(PlanProgress(request_id, cast(Planner, job.planner), int(state["plans"]), round(state["flown"], 3),
                                 round(float(np.hypot(*(job.goal[:2] - end[:2]))), 3),
                                 np.round(np.vstack([thin, end]), 3).tolist()))

    return report
