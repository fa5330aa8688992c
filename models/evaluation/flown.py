"""The flown table of ``noe evaluate --fly``: every planner flown by the fixed-wing model in wind.

The closed-loop table judges the path a rollout plans; this one flies it, as ``noe/fly`` does
(:mod:`models.flight.closed_loop`): the vehicle model tracks what the gatekeeper commits, in a mean
wind with gusts seeded per pair, seeing its pose with noise, and each row counts what happened on the
way — flights at the goal, terrain strikes, near misses, time without a verified backup, backups flown
(interventions), cross-track error and the true height above the terrain. The expert flies the path it
planned for Table 1; each policy flies once per guard. A policy flying a scaled copy of its world
plans each step in that world's frame and is flown at true size (``models.flight.scaled``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from terrains.elevation_map import ElevationMap
from terrains.layers import ElevationLayers

from ..config import ExpertConfig
from ..flight.closed_loop import (
    ClosedLoop,
    FlightReport,
    FlightSettings,
    expert_stretch_m,
    flight_summary,
    path_headings,
    path_proposer,
    planning_limits,
    tube_layer,
)
from ..flight.fixed_wing import Wind
from ..flight.guard import GuardName
from ..flight.rollout import RolloutConfig
from ..flight.scaled import flight_proposer, unscaled
from ..path import json_safe
from .metrics import EvaluationPair, PairResult
from .runs import policy_frame, policy_plan_at

if TYPE_CHECKING:
    from terrains.rendering import TerrainRenderer

    from ..flight import OnboardCalibration
    from ..policy.inference import PolicyPlanner



@dataclass(frozen=True)
class Conditions:
    """The wind and pose noise every flight of the table is flown in (the gusts seeded by pair)."""

    wind: Wind = Wind()
    pose_noise_m: float = 0.0

    def settings(self, pair: EvaluationPair) -> FlightSettings:
        return FlightSettings(wind=replace(self.wind, seed=self.wind.seed + pair.index),
                              pose_noise_m=self.pose_noise_m, noise_seed=pair.index)

    def check(self, expert: ExpertConfig) -> None:
        """Refuse, before any flight, a wind the vehicle cannot fly in."""
        self.wind.check_against(expert.cruise_speed_mps)


class Flights:
    """One terrain's flights: layers, tube and the conditions built once for every planner."""

    def __init__(self, emap: ElevationMap, expert: ExpertConfig, conditions: Conditions) -> None:
        conditions.check(expert)
        self.emap, self.expert, self.conditions = emap, expert, conditions
        self.layers = ElevationLayers.build(emap, expert.min_clearance_m, expert.max_clearance_m, expert.clearance_mode)
        self.tube = tube_layer(emap, expert)

    def fly_expert(self, results: list[PairResult], progress: Callable[[], object] | None = None) -> list[FlightReport]:
        """The expert's Table-1 paths, each flown from its start (an infeasible one is not flown)."""
        reports = []
        for result in results:
            settings = self.conditions.settings(result.pair)
            loop = self._loop(settings)
            positions = result.path.positions
            if result.path.feasible and len(positions) > 1:
                propose = path_proposer(positions, self.emap, self.layers, self.expert, settings.wind,
                                        expert_stretch_m(self.expert, RolloutConfig().execute_m))
                reports.append(loop.fly(positions[0], float(path_headings(positions)[0]), propose))
            else:
                reports.append(FlightReport(reason=f"no path to fly: {result.path.reason or 'infeasible'}"))
            if progress is not None:
                progress()
        return reports

    def fly_policy(self, name: str, policy: PolicyPlanner, renderer: TerrainRenderer, pairs: list[EvaluationPair],
                   guard: GuardName, *, k: float = 1.0, calibration: OnboardCalibration | None = None,
                   progress: Callable[[], object] | None = None) -> list[FlightReport]:
        """A policy with ``guard`` (the onboard one with ``calibration``, default the shipped) on every
        pair, re-planning at the vehicle's (noisy) pose; with ``k``
        each plan step is made in the policy's frame over the renderer's terrain (``runs.run_policy``)
        and flown at true size (``models.flight.scaled.flight_proposer``)."""
        from ..flight import Rollout

        frame, world = policy_frame(policy, renderer, self.emap, self.expert, k)
        layers = self.layers if unscaled(k) else ElevationLayers.build(
            frame, world.min_clearance_m, world.max_clearance_m, world.clearance_mode)
        reports = []
        for pair in pairs:
            settings = self.conditions.settings(pair)
            _, limits = policy_frame(policy, renderer, self.emap, planning_limits(self.expert, settings.wind), k)
            rollout = Rollout(policy_plan_at(policy, renderer), frame, limits, guard=guard, layers=layers,
                              fov_deg=policy.config.camera.fov_deg, name=name, calibration=calibration)
            yaw = math.atan2(pair.goal[1] - pair.start[1], pair.goal[0] - pair.start[0])
            propose = flight_proposer(rollout, pair.start, pair.goal, k, self.emap, self.layers, self.expert)
            reports.append(self._loop(settings).fly(pair.start, yaw, propose))
            if progress is not None:
                progress()
        return reports

    def _loop(self, settings: FlightSettings) -> ClosedLoop:
        return ClosedLoop(self.emap, self.layers, self.expert, settings, tube=self.tube)


def flown_document(flown: dict[str, dict[str, list[FlightReport]]], conditions: Conditions) -> dict[str, Any]:
    """``results.json``'s ``flown``: per planner and guard (``-`` for the expert) a summary and the per-pair rows."""
    wind = conditions.wind
    return json_safe({
        "conditions": {"wind_east_mps": wind.east_mps, "wind_north_mps": wind.north_mps,
                       "gust_mps": wind.gust_mps, "pose_noise_m": conditions.pose_noise_m},
        "planners": {name: {guard: flight_summary(reports) for guard, reports in by_guard.items()}
                     for name, by_guard in flown.items()},
        "per_pair": {f"{name}/{guard}": [_row(r) for r in reports]
                     for name, by_guard in flown.items() for guard, reports in by_guard.items()},
    })


def _row(report: FlightReport) -> dict[str, Any]:
    return {"reached_goal": report.reached_goal, "reason": report.reason, "interventions": report.interventions,
            "cross_track_p50_m": report.cross_track_percentile(50),
            "cross_track_p95_m": report.cross_track_percentile(95),
            "min_clearance_m": report.min_clearance_m, "mean_agl_m": report.mean_agl_m, "time_s": report.time_s}


COLUMNS = (("at goal", "at_goal", "{}"), ("strikes", "strikes", "{}"), ("near misses", "near_miss_flights", "{}"),
           ("without backup (s)", "without_backup_s", "{:.1f}"), ("interventions", "interventions", "{}"),
           ("cross-track p50 / p95 (m)", None, ""), ("min clearance (m)", "min_clearance_m", "{:.2f}"),
           ("above terrain (m)", "mean_agl_m", "{:.2f}"))


def flown_markdown(doc: dict[str, Any], pairs: int) -> str:
    """The flown table as markdown."""
    flown, c = doc["flown"], doc["flown"]["conditions"]
    head = (f"Wind ({c['wind_east_mps']:g}, {c['wind_north_mps']:g}) m/s east/north with {c['gust_mps']:g} m/s "
            f"gusts, pose noise {c['pose_noise_m']:g} m; {pairs} pairs.\n\n")
    lines = ["| planner | guard | " + " | ".join(name for name, _, _ in COLUMNS) + " |",
             "| --- | --- |" + " --- |" * len(COLUMNS)]
    for name, by_guard in flown["planners"].items():
        for guard, row in by_guard.items():
            cells = [f"{row['cross_track_p50_m']:.2f} / {row['cross_track_p95_m']:.2f}" if key is None
                     else _cell(fmt, row[key]) for _, key, fmt in COLUMNS]
            lines.append(f"| {name} | {guard} | " + " | ".join(cells) + " |")
    return head + "\n".join(lines) + "\n"


def _cell(fmt: str, value: Any) -> str:
    return "–" if value is None or (isinstance(value, float) and not np.isfinite(value)) else fmt.format(value)
