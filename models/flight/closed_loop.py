"""Closed-loop flights: the fixed-wing model flies committed stretches, each ending in a verified backup.

One routine behind server flights (``noe/fly``) and the closed-loop table of ``noe evaluate``. A
*proposer* turns the pose the vehicle believes it has (the true one plus pose noise) into a candidate
stretch: the next part of a policy's receding-horizon plan (:meth:`models.flight.Rollout.plan_step`) or
of the expert's path. :class:`ClosedLoop` then

1. commits the candidate only if it passes the independent check, keeps a tube of
   ``NEAR_MISS_SHARE * min_clearance_m`` clear of the terrain (the tracking error's allowance: above
   the Euclidean clearance layer of that radius), a backup loiter from its end passes too
   (:mod:`models.flight.gatekeeper`), and the model itself, flown ahead in the mean wind from the
   vehicle's state along the stretch and one turn of that backup, stays inside the tube (a stretch
   the vehicle cannot turn onto, or follow, is refused); with ``gatekeeper=False``
   (the baseline, commit then check) a candidate is flown when its own check passes, whatever lies
   beyond its end;
2. flies what is committed with :class:`models.flight.fixed_wing.FixedWing` in the wind, step by step,
   measuring cross-track error and the true clearance over the terrain;
3. when nothing can be committed, flies its current backup (an *intervention*) and asks again from a
   quarter turn further round it, up to ``max_backup_turns`` turns; then the flight ends on the backup,
   ``loitering: `` and why. The baseline instead circles at the turn radius where it is, unverified.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from terrains.elevation_map import ElevationMap
from terrains.errors import Refusal
from terrains.layers import ElevationLayers, clearance_layer
from terrains.polyline import densify

from ..config import ExpertConfig
from ..expert.verification import PathVerification
from .fixed_wing import AircraftState, Airframe, FixedWing, PathTracker, Wind, noisy_pose
from .gatekeeper import Loiter, backup_at
from .rollout import Rollout

NEAR_MISS_SHARE = 0.5
"""A moment under this share of the band's floor (``min_clearance_m``) above the terrain is a near miss."""


@dataclass(frozen=True)
class Candidate:
    """A stretch the proposer offers: from the believed pose to where the next plan would start."""

    positions: np.ndarray
    """(T, 3) samples of the stretch, its first the believed pose."""
    end_yaw: float
    """Heading at its end."""
    final: bool
    """It ends at the goal."""
    check: PathVerification
    """The independent check of ``positions``."""
    plan: object = None
    """What made it (a rollout step, or None), passed to ``on_plan``."""


@dataclass(frozen=True)
class GiveUp:
    """The proposer's word that no more candidates will come (the goal is out of reach)."""

    reason: str


Proposer = Callable[[int, np.ndarray, float], "Candidate | GiveUp | Refusal"]
"""``propose(index, believed position (3,), believed heading)``: a :class:`Candidate`, why there is none
this time (a :class:`Refusal`: the vehicle flies its backup and asks again), or :class:`GiveUp`."""


@dataclass(frozen=True)
class FlightSettings:
    """The conditions of a simulated flight."""

    wind: Wind = field(default_factory=Wind)
    """Mean wind and gusts."""
    pose_noise_m: float = 0.0
    """Standard deviation of the position error (per axis) in the pose the proposer sees."""
    noise_seed: int = 0
    """Seed of the pose noise."""
    dt_s: float = 0.05
    """Simulation step."""
    gatekeeper: bool = True
    """Commit only with a verified backup (False: the baseline, commit then check)."""
    max_backup_turns: float = 2.0
    """Turns flown on a backup, re-planning every quarter, before the flight ends on it."""
    max_candidates: int = 200
    """Candidates at most (the proposer has its own give-up rules)."""


@dataclass
class FlightReport:
    """What one closed-loop flight did."""

    reached_goal: bool = False
    reason: str = ""
    """``reached goal``, ``loitering: ...`` (ended on its verified backup), ``hit the terrain ...`` or why it stopped."""
    interventions: list[str] = field(default_factory=list)
    """Why each backup was flown (a candidate refused while airborne), in order."""
    strikes: int = 0
    """Time steps with the vehicle at or under the terrain (a flight ends at its first)."""
    near_miss_s: float = 0.0
    """Time under ``NEAR_MISS_SHARE`` of the band's floor above the terrain."""
    without_backup_s: float = 0.0
    """Time flown with no verified backup committed (0 with the gatekeeper)."""
    unsafe_holds: int = 0
    """Baseline only: holds flown on an unverified circle."""
    min_clearance_m: float = math.inf
    """Lowest true height above the terrain."""
    cross_track_m: list[float] = field(default_factory=list)
    """Cross-track error at every step."""
    agl_m: list[float] = field(default_factory=list)
    """True height above the terrain at every step."""
    positions: list[np.ndarray] = field(default_factory=list)
    """True positions, one per step."""
    time_s: float = 0.0
    """Simulated time flown."""

    def cross_track_percentile(self, q: float) -> float:
        return float(np.percentile(self.cross_track_m, q)) if self.cross_track_m else 0.0

    @property
    def mean_agl_m(self) -> float:
        return float(np.mean(self.agl_m)) if self.agl_m else math.nan


def flight_summary(reports: list[FlightReport]) -> dict[str, float | int]:
    """One row of a table of flights: counts, tracking error and height over the terrain."""
    cross = np.concatenate([np.asarray(r.cross_track_m) for r in reports if r.cross_track_m] or [np.zeros(1)])
    return {
        "flights": len(reports),
        "at_goal": sum(bool(r.reached_goal) for r in reports),
        "strikes": sum(int(r.strikes) for r in reports),
        "near_miss_flights": sum(bool(r.near_miss_s > 0) for r in reports),
        "without_backup_s": float(sum(r.without_backup_s for r in reports)),
        "unsafe_holds": sum(int(r.unsafe_holds) for r in reports),
        "loitering": sum(r.reason.startswith("loitering") for r in reports),
        "interventions": sum(len(r.interventions) for r in reports),
        "cross_track_p50_m": float(np.percentile(cross, 50)),
        "cross_track_p95_m": float(np.percentile(cross, 95)),
        "mean_agl_m": float(np.nanmean([r.mean_agl_m for r in reports])) if reports else math.nan,
        "min_clearance_m": float(min((r.min_clearance_m for r in reports), default=math.nan)),
    }


OnPose = Callable[[float, AircraftState, float, "Loiter | None"], None]
"""``on_pose(t, the vehicle's state, cross-track error, current backup)`` at take-off and after every step."""


class ClosedLoop:
    """Flies one vehicle over one terrain; one instance per flight."""

    def __init__(self, emap: ElevationMap, layers: ElevationLayers, expert: ExpertConfig,
                 settings: FlightSettings = FlightSettings(), *, on_pose: OnPose | None = None,
                 on_plan: Callable[[Candidate], None] | None = None,
                 on_intervention: Callable[[str], None] | None = None,
                 stopping: Callable[[], bool] = lambda: False, tube: ElevationMap | None = None) -> None:
        self.emap, self.layers, self.expert, self.settings = emap, layers, expert, settings
        self.tube = tube if tube is not None else tube_layer(emap, expert)
        """The Euclidean clearance layer a committed stretch keeps above (:func:`tube_layer`)."""
        self.model = FixedWing(Airframe.of(expert), settings.wind)
        self._nominal = FixedWing(self.model.airframe, Wind(settings.wind.east_mps, settings.wind.north_mps))
        """The model in the mean wind, without gusts: what a candidate is predicted with before it is committed."""
        self.report = FlightReport()
        self._rng = np.random.default_rng(settings.noise_seed)
        self._on_pose, self._on_plan, self._on_intervention = on_pose, on_plan, on_intervention
        self._stopping = stopping
        self.backup: Loiter | None = None

    def fly(self, start: np.ndarray, yaw: float, propose: Proposer) -> FlightReport:
        """From ``start`` at heading ``yaw`` until the goal, a strike, the backup or the proposer gives up."""
        state = AircraftState(np.asarray(start, dtype=np.float64).copy(), float(yaw))
        self.backup = self._backup(state.position, yaw)
        if self.backup is None and self.settings.gatekeeper:
            return self._end(f"no verified backup at the start ({start[0]:.1f}, {start[1]:.1f}): not taking off")
        if self._on_pose is not None:
            self._on_pose(0.0, state, 0.0, self.backup)
        index, turns_on_backup = 0, 0.0
        while index < self.settings.max_candidates:
            if self._stopping():
                return self._end("server shutting down")
            seen = noisy_pose(state.position, self.settings.pose_noise_m, self._rng)
            candidate = propose(index, seen, state.course)
            index += 1
            if isinstance(candidate, GiveUp):
                return self._end(f"loitering: {candidate.reason}" if self.backup is not None else candidate.reason)
            verdict = self._judge(candidate, state)
            if not isinstance(verdict, Refusal):
                assert isinstance(candidate, Candidate)
                if self._on_plan is not None:
                    self._on_plan(candidate)
                self.backup = verdict if isinstance(verdict, Loiter) else None
                stop = self._follow(state, candidate.positions)
                if stop:
                    return self._end(stop)
                if candidate.final:
                    self.report.reached_goal = True
                    return self._end("reached goal")
                turns_on_backup = 0.0
                continue
            reason = verdict.reason
            if self._on_intervention is not None:
                self._on_intervention(reason)
            self.report.interventions.append(reason)
            if turns_on_backup >= self.settings.max_backup_turns:
                return self._end(f"loitering: {reason}" if self.settings.gatekeeper else f"holding: {reason}")
            stop = self._fly_backup(state, 0.25)
            turns_on_backup += 0.25
            if stop:
                return self._end(stop)
        return self._end(("loitering: " if self.backup is not None else "") + f"gave up after {index} candidates")

    def _judge(self, candidate: Candidate | Refusal, state: AircraftState) -> Loiter | Refusal | None:
        """The backup a candidate may be committed with; None when the baseline may fly it without one;
        else why it may not be flown."""
        if isinstance(candidate, Refusal):
            return candidate
        if not candidate.check.safe:
            return Refusal(f"the plan goes {candidate.check.unsafe_reason()}")
        if not self.settings.gatekeeper:
            return None
        outside = self._outside_tube(candidate.positions, "plan")
        if outside:
            return outside
        end = candidate.positions[-1]
        backup = self._backup(end, candidate.end_yaw)
        if backup is None:
            return Refusal(f"no verified loiter from the plan's end ({end[0]:.1f}, {end[1]:.1f}, {end[2]:.1f})")
        predicted, cross_track = self._predicted(state, candidate.positions, backup)
        tube_m = NEAR_MISS_SHARE * self.expert.min_clearance_m
        if cross_track > tube_m:
            return Refusal(f"the predicted flight strays {cross_track:.1f} m from the plan, past its {tube_m:.1f} m tube")
        return self._outside_tube(predicted, "predicted flight") or backup

    def _predicted(self, state: AircraftState, positions: np.ndarray, backup: Loiter) -> tuple[np.ndarray, float]:
        """Where the vehicle would fly, (K, 3), in the mean wind along the stretch and one turn of its
        backup, and its largest cross-track error on the way."""
        copy = AircraftState(state.position.copy(), state.heading_rad, state.bank_rad, state.flight_path_rad,
                             state.course_rad)
        path = np.vstack([positions, backup.positions(self.expert)[1:]])
        tracker, dt = PathTracker(path), self.settings.dt_s
        out, worst = [copy.position.copy()], 0.0
        for _ in range(int(math.ceil((2.0 * tracker.length_m / self.model.airframe.airspeed_mps + 5.0) / dt))):
            cross_track, ended = self._nominal.step(copy, tracker, dt)
            out.append(copy.position.copy())
            worst = max(worst, cross_track)
            if ended:
                break
        return np.array(out), worst

    def _outside_tube(self, positions: np.ndarray, what: str) -> Refusal | None:
        """Why ``positions`` come closer to the terrain than the tube allows, or None."""
        dense = densify(positions, 0.25 * self.emap.resolution_m)
        x, y, z = dense.T
        low = z - np.asarray(self.tube.elevation(x, y))
        if low.min() < 0:
            i = int(np.argmin(low))
            return Refusal(f"the {what}'s tracking tube touches the terrain at ({x[i]:.1f}, {y[i]:.1f}), "
                           f"{-low.min():.2f} m too low")
        return None

    def _backup(self, position: np.ndarray, yaw: float) -> Loiter | None:
        return backup_at(position, yaw, self.emap, self.layers, self.expert, self.settings.wind)

    def _fly_backup(self, state: AircraftState, turns: float) -> str:
        """Fly ``turns`` of the backup loiter (the baseline: a circle at the turn radius where it is)."""
        if self.backup is not None:
            path = self.backup.positions(self.expert, turns=1.0 + turns)
            tracker_path = _from_nearest(path, state.position, turns * 2 * math.pi * self.backup.radius_m)
            return self._follow(state, tracker_path)
        self.report.unsafe_holds += 1
        r = self.expert.turn_radius_m
        centre = state.position[:2] + r * np.array([-math.sin(state.course), math.cos(state.course)])
        angle = math.atan2(state.position[1] - centre[1], state.position[0] - centre[0]) + np.linspace(
            0.0, turns * 2 * math.pi, max(8, int(turns * 2 * math.pi * r / self.expert.step_m)))
        circle = np.column_stack([centre[0] + r * np.cos(angle), centre[1] + r * np.sin(angle),
                                  np.full(len(angle), state.position[2])])
        return self._follow(state, circle)

    def _follow(self, state: AircraftState, path: np.ndarray) -> str:
        """Fly the model along ``path``; a non-empty return ends the flight (a strike)."""
        tracker = PathTracker(path)
        dt = self.settings.dt_s
        limit = int(math.ceil((3.0 * tracker.length_m / self.model.airframe.airspeed_mps + 10.0) / dt))
        floor = NEAR_MISS_SHARE * self.expert.min_clearance_m
        for _ in range(limit):
            if self._stopping():
                return "server shutting down"
            cross_track, ended = self.model.step(state, tracker, dt)
            report = self.report
            report.time_s += dt
            x, y, z = state.position
            if not self.emap.contains(x, y):
                return f"left the map at ({x:.1f}, {y:.1f})"
            agl = z - float(self.emap.elevation(x, y))
            report.cross_track_m.append(cross_track)
            report.agl_m.append(agl)
            report.positions.append(state.position.copy())
            report.min_clearance_m = min(report.min_clearance_m, agl)
            report.near_miss_s += dt * (agl < floor)
            report.without_backup_s += dt * (self.backup is None)
            if self._on_pose is not None:
                self._on_pose(report.time_s, state, cross_track, self.backup)
            if agl <= 0:
                report.strikes += 1
                return f"hit the terrain at ({x:.1f}, {y:.1f})"
            if ended:
                return ""
        return ""

    def _end(self, reason: str) -> FlightReport:
        self.report.reason = reason
        return self.report


def tube_layer(emap: ElevationMap, expert: ExpertConfig) -> ElevationMap:
    """The layer ``NEAR_MISS_SHARE * min_clearance_m`` (Euclidean) above the terrain: a stretch above it
    keeps a vehicle within that distance of it off the ground."""
    return clearance_layer(emap, NEAR_MISS_SHARE * expert.min_clearance_m)


def planning_limits(expert: ExpertConfig, wind: Wind) -> ExpertConfig:
    """The limits a flight's plans are made flyable with: the turn radius a bank-limited turn drifts
    to downwind in the mean wind plus one gust sigma, so that what is committed can be tracked (the
    gatekeeper's predicted flight and tube take the rest)."""
    from dataclasses import replace

    grown = expert.turn_radius_m * (1.0 + (wind.mean_speed_mps + wind.gust_mps) / expert.cruise_speed_mps) ** 2
    return replace(expert, turn_radius_m=grown)


def _from_nearest(path: np.ndarray, position: np.ndarray, length_m: float) -> np.ndarray:
    """The part of ``path`` from its point nearest ``position`` for ``length_m`` of arc length."""
    i = int(np.argmin(np.linalg.norm(path - position, axis=1)))
    rest = path[i:]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(rest, axis=0), axis=1))])
    return rest[: max(2, int(np.searchsorted(arc, length_m, side="right")))]


def rollout_proposer(rollout: Rollout, start: np.ndarray, goal: np.ndarray) -> Proposer:
    """Candidates from a policy's receding-horizon plans, each the committed part of one plan; it
    gives up by the rollout's own rules (plans, path length, plans without getting closer)."""
    memory = rollout.new_memory()
    cfg = rollout.config
    straight = float(np.hypot(*(goal[:2] - start[:2])))
    cap = cfg.max_length_factor * straight + cfg.length_slack_m
    progress = _Progress(np.asarray(start, dtype=np.float64), straight)

    def propose(index: int, position: np.ndarray, yaw: float) -> Candidate | GiveUp | Refusal:
        remaining = progress.update(position, goal)
        where = f"{remaining:.1f} m from the goal"
        if index >= rollout.max_plans:
            return GiveUp(f"gave up after {index} plans, {where}")
        if progress.flown_m > cap:
            return GiveUp(f"gave up: {progress.flown_m:.0f} m flown, over the cap of {cap:.0f} m, {where}")
        if progress.stalled > 2 * rollout.stall_plans:
            return GiveUp(f"gave up: {progress.stalled} plans in a row came no closer to the goal, {where}")
        step = rollout.plan_step(index, position, yaw, goal, memory)
        if isinstance(step, Refusal):
            return step
        return Candidate(step.positions, step.end_yaw, step.final, step.check, step)

    return propose


@dataclass
class _Progress:
    """How a flight gets on towards its goal, from the poses it plans at."""

    last: np.ndarray
    best_m: float
    flown_m: float = 0.0
    stalled: int = 0

    def update(self, position: np.ndarray, goal: np.ndarray) -> float:
        """Take a new pose; returns the horizontal distance left."""
        remaining = float(np.hypot(*(goal[:2] - position[:2])))
        self.flown_m += float(np.linalg.norm(position - self.last))
        self.last = position
        self.stalled = 0 if remaining < self.best_m - 1.0 else self.stalled + 1
        self.best_m = min(self.best_m, remaining)
        return remaining


def path_headings(path: np.ndarray) -> np.ndarray:
    """(T,) the heading of each sample of a dense path (its tangent)."""
    return np.arctan2(np.gradient(path[:, 1]), np.gradient(path[:, 0]))


def expert_stretch_m(expert: ExpertConfig, execute_m: float) -> float:
    """How far each stretch of the expert's path reaches for ``expert``'s vehicle: a policy step's
    ``execute_m`` (30 m for the paper's vehicle) times its turn radius over the paper's, so that a
    kilometre path is as many stretches as the paper's 100 m one."""
    return execute_m * expert.turn_radius_m / ExpertConfig().turn_radius_m


def path_proposer(path: np.ndarray, emap: ElevationMap, layers: ElevationLayers, expert: ExpertConfig, wind: Wind,
                  execute_m: float) -> Proposer:
    """Candidates along a planned path (the expert's): from the point nearest the believed pose to the
    first point ``execute_m`` or more further on where a backup verifies, or the path's end."""
    from ..expert.verification import verify_path

    tracker = PathTracker(path)
    arc, yaws = tracker.arc, path_headings(path)

    def propose(index: int, position: np.ndarray, yaw: float) -> Candidate | Refusal:
        s, _ = tracker.locate(position, window_m=4.0 * execute_m)
        i = int(np.searchsorted(arc, s, side="left"))
        end = len(path) - 1
        for target in np.arange(s + execute_m, arc[-1], execute_m):
            j = int(np.searchsorted(arc, target, side="left"))
            if backup_at(path[j], float(yaws[j]), emap, layers, expert, wind) is not None:
                end = j
                break
        stretch = path[min(i, end - 1): end + 1]
        return Candidate(stretch, float(yaws[end]), end == len(path) - 1, verify_path(stretch, emap, expert, layers))

    return propose
