"""The receding-horizon rollout: how a policy flies from a start to a goal, plan after plan.

One routine for every caller: server plans (``mode: rollout``), server flights and
``noe evaluate --receding-horizon``. It knows nothing of renderers or networks: it is given a
``plan_at(position, goal)`` callable (the server's ``PolicyRunner.policy_plan``, or a renderer
and a :class:`models.policy.PolicyPlanner` in the evaluation) that renders the cameras at a
position facing the goal (roll = pitch = 0, the training distribution) and returns the policy's plan.

Each step, from the vehicle's pose:

1. plan at the pose (or, within ``reach_m`` of the goal, skip the policy and fly to the goal);
   a plan passing within ``reach_m`` of the goal is cut at its nearest point and continued to the goal;
2. guard it (``models.flight.guard``) and, if the guard repairs plans (all but ``none``), make it
   flyable (``models.flight.flyable``: Owen curves, 0.15 m samples), fitted into the guard's floor
   and ceiling;
3. commit the first ``execute_m`` of it (under the onboard guard its calibration's, 10 m for the
   shipped one; all of it when it ends at the goal), and verify that part with the independent
   check (``models.expert.verification``: map, terrain, vehicle limits);
4. if it is unsafe (with a guard; or, unguarded, if it goes under the terrain or off the map), the
   rollout stops there, saying where and why, and returns what it has flown. Under the map guard a
   step is also a gatekeeper's commit (``models.flight.gatekeeper``): one that is unsafe, or that
   ends where no verified backup loiter starts, is replaced by a quarter turn of the backup loiter
   from the pose (``backup_at``), climbing on it toward the top of the band, and the policy plans
   again from there, up to ``max_backup_turns`` turns in a row. A vehicle that climbs at 0.15 rad
   can otherwise be left before a ridge it cannot clear straight on; the expert's own answer is a
   loiter, as in ethz-asl/terrain-navigation.

It gives up, with the reason, after ``max_plans`` plans, when the path grows longer than
``max_length_factor`` times the straight line (plus ``length_slack_m``), when ``stall_plans`` plans
in a row bring it no closer to the goal, when the policy's plan does not move the vehicle, or when
the deadline passes. ``mode: single`` is one step, the whole plan committed, no goal approach:
the paper's protocol (with guard ``none`` exactly ``PolicyPlanner.plan_to_goal``'s path).

Guard ``none`` commits the policy's own waypoints (the polyline), so that a single unguarded step
is the paper's protocol; the onboard guard uses the map only to *judge* (step 3), never to repair.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from terrains.camera import quaternion_from_euler
from terrains.elevation_map import ElevationMap
from terrains.errors import NoeError, Refusal
from terrains.layers import ElevationLayers
from terrains.polyline import arc_length, polyline_length, segment_lengths

from ..config import ExpertConfig
from ..expert.owen import sample_quaternions
from ..expert.verification import PathVerification, verify_joined, verify_path
from ..path import PlannedPath
from .calibration import OnboardCalibration, shipped_calibration
from .flyable import FlyablePath, flyable_path, profile_slope
from .gatekeeper import Loiter, backup_at, climbing_loiter, loiter_yaws
from .guard import CHANGE_EPS_M, GuardName, Repairs, fit_profile, guard_waypoints, make_guard
from .predicted_terrain import PredictedTerrain

if TYPE_CHECKING:
    from ..policy.inference import PolicyPlan

BACKUP_TURNS_PER_STEP = 0.25
"""A step on the backup loiter flies this much of a turn, then the policy plans again."""

PlanAt = Callable[[np.ndarray, np.ndarray], tuple[PlannedPath, "PolicyPlan", Any, float]]
"""``plan_at(position (3,), goal (3,)) -> (path, plan, images, render_ms)``: one policy plan at a
position, facing the goal (``PolicyRunner.policy_plan``'s form)."""


@dataclass(frozen=True)
class RolloutConfig:
    """How a rollout flies its plans and when it gives up."""

    execute_m: float = 30.0
    """Arc length flown of each plan before the next (three of the policy's 10 m waypoints); the
    onboard guard flies its calibration's (``OnboardCalibration.execute_m``)."""
    reach_m: float = 10.0
    """A plan passing this close to the goal (horizontally) is flown to the goal; this close, no plan is needed."""
    max_plans: int = 60
    """Plans at most, counted in ``execute_m`` steps (a guard with shorter steps gets as many more:
    the shipped onboard guard 180 of 10 m); then the rollout gives up."""
    max_length_factor: float = 3.0
    """Give up when the path is longer than this times the start-goal distance plus ``length_slack_m``."""
    length_slack_m: float = 100.0
    """Added to the length cap, so short requests may detour."""
    stall_plans: int = 5
    """Give up when this many plans in a row bring the vehicle no closer to the goal, counted in
    ``execute_m`` steps as ``max_plans`` is (150 m of flight either way)."""
    min_spacing_m: float = 6.0
    """Waypoints closer than this (horizontally) to the previous one are dropped (two turn radii)."""
    band_margin_m: float = 0.25
    """The map guard keeps this far inside the band, so the exact dense check still passes."""
    max_backup_turns: float = 2.0
    """Turns of the backup loiter flown in a row, a quarter per step, before the rollout gives up."""

    def __post_init__(self) -> None:
        positive = ("execute_m", "reach_m", "max_plans", "max_length_factor", "stall_plans", "min_spacing_m",
                    "max_backup_turns")
        for name in positive:
            if not getattr(self, name) > 0:
                raise NoeError(f"RolloutConfig.{name} must be positive, got {getattr(self, name)!r}")
        if not (self.length_slack_m >= 0 and self.band_margin_m >= 0):
            raise NoeError("RolloutConfig.length_slack_m and band_margin_m must be non-negative")


@dataclass(frozen=True)
class RolloutStep:
    """One plan and the part of it that is flown."""

    index: int
    """0 for the plan from the start."""
    positions: np.ndarray
    """(T, 3) the committed path of this step, from the pose it started at."""
    quaternions_wxyz: np.ndarray
    """(T, 4) attitude at each position."""
    raw: np.ndarray
    """(K, 3) the pose and the policy's own waypoints toward the same stretch (what the guard changed)."""
    plan: PolicyPlan | None
    """The policy's plan; None for the last stretch to the goal, flown without one."""
    images: Any
    """The camera images the plan was made from (None without a plan)."""
    mode: int | None
    """The mode flown (the onboard guard may prefer another than the policy's lowest-cost one)."""
    render_ms: float
    """Time spent rendering the cameras for this plan."""
    check: PathVerification
    """The independent check of ``positions``."""
    repairs: Repairs
    """What the guard and the flyable-path step changed in this step."""
    final: bool
    """The step ends at the goal."""
    end_yaw: float
    """Heading at the last position, where the next step starts."""
    backup: bool = False
    """The plan was unsafe and a quarter turn of the verified backup loiter was flown instead
    (``plan`` is the refused plan, ``mode`` None, ``raw`` the pose alone)."""

    @property
    def safe(self) -> bool:
        """Inside the map, above the terrain, within the vehicle's limits."""
        return self.check.safe

    @property
    def crashed(self) -> bool:
        """Leaves the map or goes under the terrain: a flight cannot go on after it."""
        return not self.check.inside_map or self.check.min_clearance_m <= 0


@dataclass
class RolloutRun:
    """A rollout in progress: iterate for its steps; ``reached_goal`` and ``reason`` are set at the end."""

    steps: Iterator[RolloutStep]
    """The steps, made as they are asked for."""
    reached_goal: bool = False
    """The last step ended at the goal."""
    reason: str = ""
    """Why it stopped short of the goal; empty when it reached it."""

    def __iter__(self) -> Iterator[RolloutStep]:
        return self.steps


@dataclass(frozen=True)
class RolloutResult:
    """A whole rollout: the path flown, and what happened on the way."""

    path: PlannedPath
    """Start to the last committed point, feasible only if it reached the goal (the caller verifies it)."""
    raw: np.ndarray
    """(K, 3) the policy's raw waypoints of every step, joined."""
    steps: list[RolloutStep] = field(default_factory=list)
    """Every step made."""
    reached_goal: bool = False
    """It ended at the goal."""
    repairs: Repairs = field(default_factory=Repairs)
    """What the guard changed, over all steps."""
    check: PathVerification | None = None
    """The independent check of ``path`` (None for a path of one point): a single step's own check,
    else the joined path's, so that whoever answers with the path need not verify it again."""

    @property
    def plans(self) -> int:
        return sum(step.plan is not None for step in self.steps)


class Rollout:
    """Flies a policy with a guard over one terrain; one instance serves many rollouts."""

    def __init__(self, plan_at: PlanAt, emap: ElevationMap, expert: ExpertConfig, *, guard: GuardName = "map",
                 config: RolloutConfig | None = None, layers: ElevationLayers | None = None,
                 fov_deg: float = 90.0, name: str = "policy", calibration: OnboardCalibration | None = None) -> None:
        """``fov_deg`` is the vertical field of view of the policy's forward camera, whose predicted
        depth the onboard guard reads; ``calibration`` the error model and margin of that policy's
        predictions (default: the shipped checkpoints', :func:`~.calibration.shipped_calibration`)."""
        self.plan_at = plan_at
        self.name = name
        """The planner named in the paths it makes."""
        self.emap = emap
        self.expert = expert
        self.config = config or RolloutConfig()
        self.calibration = calibration or shipped_calibration()
        """The onboard guard's error model and margin."""
        self.layers = layers or ElevationLayers.build(emap, expert.min_clearance_m, expert.max_clearance_m,
                                                      expert.clearance_mode)
        self.guard = make_guard(guard, emap=emap, layers=self.layers, clearance_m=expert.min_clearance_m,
                                band_margin_m=self.config.band_margin_m,
                                onboard_k_sigma=self.calibration.k_sigma, fov_deg=fov_deg)
        """The guard around every plan (:mod:`models.flight.guard`)."""
        self.execute_m = self.calibration.execute_m if guard == "onboard" else self.config.execute_m
        """Arc length flown of each plan before the next: the onboard guard's margin was measured on
        stretches of its calibration's length (the shipped one's 10 m: its ground is its own
        predictions, trusted nearest, so it flies the near part of a plan and plans again). Every
        step flies at least to the plan's first waypoint: a curve that loops to it (in wind the turn
        radius grows) is flown whole, or every next plan would start the loop again."""
        steps = self.config.execute_m / self.execute_m
        self.max_plans = math.ceil(self.config.max_plans * steps - 1e-9)
        """``RolloutConfig.max_plans`` in this rollout's steps."""
        self.stall_plans = math.ceil(self.config.stall_plans * steps - 1e-9)
        """``RolloutConfig.stall_plans`` in this rollout's steps."""

    # -- whole rollouts ---------------------------------------------------------------------

    def run(self, start: np.ndarray, goal: np.ndarray, *, single: bool = False,
            deadline: float | None = None, on_step: Callable[[RolloutStep], None] | None = None) -> RolloutResult:
        """All steps from ``start`` to ``goal`` joined into one path; ``on_step`` sees each as it is made."""
        t0 = time.perf_counter()
        run = self.start(start, goal, single=single, deadline=deadline)
        steps = []
        for step in run:
            steps.append(step)
            if on_step is not None:
                on_step(step)
        return self._joined(np.asarray(start, dtype=np.float64), goal, steps, run, time.perf_counter() - t0)

    def start(self, start: np.ndarray, goal: np.ndarray, *, single: bool = False,
              deadline: float | None = None) -> RolloutRun:
        """A rollout whose steps are made one at a time, as a flight flies them."""
        run = RolloutRun(iter(()))
        run.steps = self._steps(run, np.asarray(start, dtype=np.float64), np.asarray(goal, dtype=np.float64),
                                single, deadline)
        return run

    def _joined(self, start: np.ndarray, goal: np.ndarray, steps: list[RolloutStep], run: RolloutRun,
                elapsed_s: float) -> RolloutResult:
        positions = [start[None]] + [s.positions[1:] for s in steps]
        quaternions = [steps[0].quaternions_wxyz[:1] if steps else _facing(start, goal)[None]]
        quaternions += [s.quaternions_wxyz[1:] for s in steps]
        raw = np.vstack([start[None]] + [s.raw[1:] for s in steps])
        repairs = sum((s.repairs for s in steps), Repairs())
        feasible = run.reached_goal or (bool(steps) and steps[-1].index == 0 and not run.reason)
        joined = np.vstack(positions)
        path = PlannedPath(self.name, feasible and all(s.safe for s in steps), joined, np.vstack(quaternions),
                           elapsed_s, "" if feasible else run.reason)
        return RolloutResult(path, raw, steps, run.reached_goal, repairs, self._verified(joined, steps))

    def _verified(self, joined: np.ndarray, steps: list[RolloutStep]) -> PathVerification | None:
        """The check of the joined path, from its steps' own checks (:func:`verify_joined`)."""
        if len(joined) < 2:
            return None
        return verify_joined(joined, [(s.positions, s.check) for s in steps], self.emap, self.expert, self.layers)

    def plan_step(self, index: int, position: np.ndarray, yaw: float, goal: np.ndarray,
                  memory: PredictedTerrain) -> RolloutStep | Refusal:
        """One step from any pose, for a flight whose vehicle is not exactly where its last step ended
        (``memory``: the onboard guard's terrain, one per flight, from :meth:`new_memory`)."""
        goal = np.asarray(goal, dtype=np.float64)
        refused = self._refuse_goal(goal)
        return refused or self._step(index, np.asarray(position, dtype=np.float64), yaw, goal, False, memory)

    def new_memory(self) -> PredictedTerrain:
        """An empty onboard-guard terrain for one flight."""
        return PredictedTerrain(self.emap.size_m, calibration=self.calibration)

    # -- steps ------------------------------------------------------------------------------

    def _steps(self, run: RolloutRun, start: np.ndarray, goal: np.ndarray, single: bool,
               deadline: float | None) -> Iterator[RolloutStep]:
        cfg = self.config
        position, yaw = start, _yaw(start, goal)
        straight = _horizontal(start, goal)
        flown, plans, best, stalled, backup_turns = 0.0, 0, straight, 0, 0.0
        pose_backup: Loiter | None = None  # the map guard's backup from the pose, where the last step found it
        # the onboard guard's terrain, its own predictions only; the others never read it, and a grid
        # the map's size is no small thing to allocate per request on a large map
        memory = self.new_memory() if self.guard.name == "onboard" else PredictedTerrain((0.0, 0.0))
        refused = self._refuse_goal(goal)
        if refused is not None:
            run.reason = refused.reason
            return
        for index in range(self.max_plans + 1):
            if index and np.linalg.norm(goal - position) <= self.expert.goal_tolerance_m:
                run.reached_goal = True
                return
            remaining = _horizontal(position, goal)
            stop = self._stop_reason(plans, flown, straight, remaining, stalled, deadline) if index else None
            if stop is not None:
                run.reason = stop.reason
                return
            step = self._step(index, position, yaw, goal, single, memory)
            if isinstance(step, Refusal):
                run.reason = step.reason
                return
            if not single and self.guard.name == "map":
                step, pose_backup = self._gatekept(step, position, yaw, pose_backup)
            plans += step.plan is not None
            yield step
            if step.crashed or (self.guard.repairs and not step.safe):
                run.reason = f"the path goes {step.check.unsafe_reason(flown)} (plan {plans})"
                return
            if single:
                return
            flown += polyline_length(step.positions)
            position, yaw = step.positions[-1], step.end_yaw
            if step.final:
                run.reached_goal = True
                return
            if step.backup:  # the backup's own cap, not the stall count, bounds a loiter
                backup_turns += BACKUP_TURNS_PER_STEP
                if backup_turns >= cfg.max_backup_turns - 1e-9:
                    run.reason = (f"loitering: {backup_turns:g} turns of the backup loiter and still no safe plan "
                                  f"(plan {plans}), {_horizontal(position, goal):.1f} m from the goal")
                    return
                continue
            backup_turns = 0.0
            now = _horizontal(position, goal)
            stalled = 0 if now < best - 1.0 else stalled + 1
            best = min(best, now)
        run.reason = f"gave up after {plans} plans, {_horizontal(position, goal):.1f} m from the goal"

    def _refuse_goal(self, goal: np.ndarray) -> Refusal | None:
        """Why the goal cannot be reached at all, or None."""
        if not self.emap.contains(goal[0], goal[1]):
            return Refusal(f"the goal ({goal[0]:.1f}, {goal[1]:.1f}) is outside the map")
        ground = float(self.emap.elevation(goal[0], goal[1]))
        if goal[2] <= ground:
            return Refusal(f"the goal z = {goal[2]:.1f} m is under the terrain ({ground:.1f} m)")
        return self.guard.refuse_goal(goal)

    def _stop_reason(self, plans: int, flown: float, straight: float, remaining: float, stalled: int,
                     deadline: float | None) -> Refusal | None:
        """Why the rollout gives up before its next plan, or None."""
        cfg = self.config
        where = f"{remaining:.1f} m from the goal"
        if deadline is not None and time.perf_counter() > deadline:
            return Refusal(f"ran out of its time budget after {plans} plans, {where}")
        if plans >= self.max_plans:
            return Refusal(f"gave up after {plans} plans, {where}")
        cap = cfg.max_length_factor * straight + cfg.length_slack_m
        if flown > cap:
            return Refusal(f"gave up: the path is {flown:.0f} m long, over its cap of {cap:.0f} m, {where}")
        if stalled >= self.stall_plans:
            return Refusal(f"gave up: {stalled} plans in a row came no closer to the goal, {where}")
        return None

    def _step(self, index: int, position: np.ndarray, yaw: float, goal: np.ndarray, single: bool,
              memory: PredictedTerrain) -> RolloutStep | Refusal:
        """One plan from the pose, guarded, flyable, committed and checked; or why there is none."""
        cfg = self.config
        plan, images, render_ms, mode, terrain = None, None, 0.0, None, None
        if not single and _horizontal(position, goal) <= cfg.reach_m:
            waypoints, predicted, final = goal[None], None, True
        else:
            _, plan, images, render_ms = self.plan_at(position, goal)
            mode, ground, terrain = self.guard.choose(plan, position, _yaw(position, goal), memory)
            waypoints, predicted = plan.modes[mode], ground[mode]
            final = False
            if not single:
                near = np.hypot(*(waypoints[:, :2] - goal[:2]).T)
                if near.min() <= cfg.reach_m:
                    cut = int(np.argmin(near)) + 1
                    waypoints, predicted, final = np.vstack([waypoints[:cut], goal]), predicted[:cut], True
        raw = np.vstack([position, waypoints])
        if self.guard.repairs:
            flown = self._guarded(yaw, raw, predicted, terrain, final, single)
        else:
            flown = self._unguarded(yaw, raw, final, single, planned=plan is not None)
        if isinstance(flown, Refusal):
            return flown
        repairs = flown.repairs
        if plan is not None and mode != plan.chosen:
            repairs = replace(repairs, modes_switched=1, plans_changed=1)
        check = verify_path(flown.positions, self.emap, self.expert, self.layers)
        return RolloutStep(index, flown.positions, flown.quaternions, flown.raw, plan, images, mode, render_ms,
                           check, repairs, final and flown.complete, flown.end_yaw)

    def _gatekept(self, step: RolloutStep, position: np.ndarray, yaw: float,
                  pose_backup: Loiter | None) -> tuple[RolloutStep, Loiter | None]:
        """The step the map guard commits (the gatekeeper's rule), and the backup from where it ends
        (None: not looked for). A safe step that ends at the goal, or where a verified backup loiter
        starts, is flown; any other is replaced by a quarter turn of the pose's backup loiter
        (``pose_backup``, found by the last step, else looked for now), or kept where the pose has none."""
        if step.safe and step.final:
            return step, None
        end = backup_at(step.positions[-1], step.end_yaw, self.emap, self.layers, self.expert) if step.safe else None
        if end is not None:
            return step, end
        loiter = pose_backup or backup_at(position, yaw, self.emap, self.layers, self.expert)
        return (step, None) if loiter is None else (self._backup_step(step, loiter, position), None)

    def _backup_step(self, refused: RolloutStep, loiter: Loiter, position: np.ndarray) -> RolloutStep:
        """A quarter turn of the pose's backup ``loiter``, climbing, instead of the ``refused`` step."""
        circle = climbing_loiter(loiter, self.layers).positions(self.expert, turns=1.0)
        quarter = BACKUP_TURNS_PER_STEP * 2.0 * math.pi * loiter.radius_m
        positions = circle[: max(2, int(np.searchsorted(arc_length(circle, horizontal=True), quarter, side="right")))]
        yaws = loiter_yaws(positions, loiter)
        check = verify_path(positions, self.emap, self.expert, self.layers)
        return replace(refused, positions=positions, quaternions_wxyz=sample_quaternions(positions, yaws),
                       raw=position[None], mode=None, check=check,
                       repairs=Repairs(plans=int(refused.plan is not None), plans_changed=1), final=False,
                       end_yaw=float(yaws[-1]), backup=True)

    def _commit(self, points: np.ndarray, final: bool, single: bool, first: int = 2) -> int:
        """How many of a plan's points (its waypoints, or its flyable samples) are flown: all of a
        single plan; :attr:`execute_m` of the others but at least the ``first`` that reach its first
        waypoint, or all of a plan ending at the goal once what is left after that is within
        ``reach_m`` of it (no step is then left to do without a plan)."""
        cfg = self.config
        if single:
            return len(points)
        n = _points_within(points, self.execute_m)
        if final and (n >= len(points) or _horizontal(points[n - 1], points[-1]) <= cfg.reach_m):
            return len(points)
        return max(n, min(first, len(points)))

    def _unguarded(self, yaw: float, raw: np.ndarray, final: bool, single: bool, *, planned: bool) -> _Flown:
        """The pose and the policy's waypoints ``raw`` flown as the polyline they are."""
        n = self._commit(raw, final, single)
        committed = raw[:n]
        repairs = Repairs(plans=int(planned), flown_m=polyline_length(committed))
        return _Flown(committed, _polyline_quaternions(committed, yaw), repairs, committed,
                      _yaw(committed[-2], committed[-1]), n == len(raw))

    def _guarded(self, yaw: float, raw: np.ndarray, predicted: np.ndarray | None, terrain: PredictedTerrain | None,
                 final: bool, single: bool) -> _Flown | Refusal:
        """The pose and the policy's waypoints ``raw`` fitted into the guard's band and made flyable.

        ``predicted`` is the policy's ground under each waypoint, ``terrain`` what the guard knows
        of the ground between them (:meth:`Guard.choose`)."""
        keep, floor, ceiling = self.guard.waypoint_band(raw, predicted, final)
        points, raw = raw[keep], raw[keep]
        if final:  # the goal is where it is
            floor[-1], ceiling[-1] = min(floor[-1], points[-1, 2]), max(ceiling[-1], points[-1, 2])
        points[1:, 2], lifted, lowered = guard_waypoints(points[1:, 2], floor, ceiling)
        fly = flyable_path(yaw, points, self.expert, min_spacing_m=self.config.min_spacing_m)
        if fly is None:
            return Refusal("the policy's plan does not move the vehicle")
        fly = fly.with_altitudes(self._profile(fly, floor, terrain, final))
        n = self._commit(fly.positions, final, single, first=int(np.searchsorted(fly.segment, 1.0)) + 1)
        committed = fly.positions[:n]
        change = committed[:, 2] - _raw_altitude(fly.segment[:n], raw[fly.kept, 2])
        steps = segment_lengths(committed)
        toward = fly.kept[min(int(fly.segment[n - 1]) + 1, len(fly.kept) - 1)]
        repairs = Repairs(
            plans=1, plans_changed=int(np.abs(change).max(initial=0.0) > CHANGE_EPS_M),
            waypoints_lifted=lifted, waypoints_lowered=lowered,
            waypoints_dropped=int((~keep).sum()) + fly.dropped,
            flown_m=float(steps.sum()), height_added_m2=float((0.5 * (change[1:] + change[:-1]) * steps).sum()),
            max_height_added_m=float(max(change.max(initial=0.0), 0.0)),
            max_height_removed_m=float(max(-change.min(initial=0.0), 0.0)),
        )
        quaternions = sample_quaternions(committed, fly.yaws[:n])
        return _Flown(committed, quaternions, repairs, raw[: toward + 1], float(fly.yaws[n - 1]), n == len(fly.positions))

    def _profile(self, fly: FlyablePath, waypoint_floor: np.ndarray, terrain: PredictedTerrain | None,
                 final: bool) -> np.ndarray:
        """The flyable curve's altitudes fitted into the guard's floor and ceiling at every sample."""
        p = fly.positions
        floor, ceiling = self.guard.sample_band(fly, waypoint_floor, terrain)
        return fit_profile(arc_length(p, horizontal=True), p[:, 2], floor, ceiling, profile_slope(self.expert),
                           pin_end=final)


@dataclass(frozen=True)
class _Flown:
    """The part of one plan that is flown, before its check."""

    positions: np.ndarray
    """(T, 3) committed positions, from the pose."""
    quaternions: np.ndarray
    """(T, 4) attitude at each."""
    repairs: Repairs
    """What the guard and the flyable path changed."""
    raw: np.ndarray
    """(K, 3) the pose and the policy's waypoints toward the committed part."""
    end_yaw: float
    """Heading at the last position."""
    complete: bool
    """All of the plan is committed."""


# -- helpers ----------------------------------------------------------------------------------


def _horizontal(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.hypot(b[0] - a[0], b[1] - a[1]))


def _yaw(a: np.ndarray, b: np.ndarray) -> float:
    return math.atan2(b[1] - a[1], b[0] - a[0])


def _facing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return quaternion_from_euler(0.0, 0.0, _yaw(a, b))


def _points_within(points: np.ndarray, execute_m: float) -> int:
    """How many points from the first lie within ``execute_m`` of arc length (at least two)."""
    return max(2, int(np.searchsorted(arc_length(points), execute_m + 1e-9, side="right")))


def _raw_altitude(segment: np.ndarray, kept_z: np.ndarray) -> np.ndarray:
    """The raw plan's altitude under each sample: its waypoints' z, linear along each curve."""
    i = np.minimum(np.floor(segment).astype(int), len(kept_z) - 2)
    f = segment - i
    return kept_z[i] + f * (kept_z[i + 1] - kept_z[i])


def _polyline_quaternions(points: np.ndarray, start_yaw: float) -> np.ndarray:
    from ..policy.inference import path_quaternions

    return path_quaternions(points, quaternion_from_euler(0.0, 0.0, start_yaw))
