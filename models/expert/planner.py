"""The expert planner: OMPL RRT* over a Dubins airplane, kept low between two elevation layers.

After the paper (Section 2.3) and Lim et al. 2024 (ethz-asl/terrain-navigation): the state space is
``ompl.base.OwenStateSpace`` (x, y, z, yaw; minimum turn radius 3 m, maximum flight-path angle
0.6 rad — the paper's "0.6 rad/s" read as an angle, the only reading the model has a parameter
for), states are valid inside the map and between ``Elevation_min`` and ``Elevation_max``
(:mod:`models.expert.validity`), and the cost is the NOE objective of :mod:`models.expert.objective`.

Requests, and what happens to bad ones (one rule: a malformed question raises, an impossible one
is answered):

- Start and goal are :class:`models.path.Waypoint`-like (``x``, ``y``, optional ``z``, ``yaw``).
  ``z`` None is halfway between the layers; ``yaw`` None faces from the start toward the goal.
- Not a finite number (NaN, infinity, text) -> :class:`terrains.NoeError`.
- Outside the map, under the terrain, outside the layers, or no exact solution within the budget
  -> ``PlannedPath(feasible=False, reason=...)``.

The answer is the solution sampled at constant cruise speed, one sample every ``step_m`` (0.15 m),
with orientations from the state's yaw and the flight-path pitch (roll is 0: the Dubins airplane
has none). It is checked by :func:`models.expert.verification.verify_path` before it is called feasible.

``solve()`` holds the GIL (docs/CONVENTIONS.md, "Traps"): responsive callers run plans in processes; the planner
pickles as its map and configuration, and rebuilds its layers on the other side.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from terrains.elevation_map import ElevationMap
from terrains.errors import NoeError, Refusal
from terrains.layers import ElevationLayers
from terrains.observers import Observer, check_observers
from terrains.polyline import arc_length

from ..config import ExpertConfig
from ..path import PlannedPath
from .exposure_cost import ExposureFloor
from .objective import NoeObjective
from .owen import owen_space, sample_quaternions, sample_states
from .validity import LayerValidity
from .verification import PathVerification, verify_path

PLANNING_MARGIN_PER_CHECK_STEP = 0.05
"""The planner keeps this share of its motion-check step inside the band (5 cm at the paper's 1 m),
so its output passes the exact dense verification: between two checks the layer can rise above the
curve by an amount that grows with the distance between them."""

PROGRESS_PERIOD_S = 0.25
"""How often ``plan`` reports progress to its caller."""

State = tuple[float, float, float, float]
"""(x, y, z, yaw) of a resolved start or goal."""
Progress = Callable[[float, "float | None"], None]
"""``on_progress(elapsed_s, best_cost)``; best_cost is None until a first solution."""


class PoseLike(Protocol):
    """A start or goal: :class:`models.path.Waypoint`, or a wire message with the same fields."""

    @property
    def x(self) -> float: ...
    @property
    def y(self) -> float: ...
    @property
    def z(self) -> float | None: ...
    @property
    def yaw(self) -> float | None: ...


def _number(value: Any, what: str) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise NoeError(f"{what} must be a number, got {value!r}") from None
    if not math.isfinite(out):
        raise NoeError(f"{what} must be a finite number, got {value!r}")
    return out


class ExpertPlanner:
    """RRT* over ``OwenStateSpace`` minimising the NOE cost; one instance serves many requests."""

    name = "expert"

    def __init__(self, emap: ElevationMap, config: ExpertConfig | None = None) -> None:
        config = ExpertConfig() if config is None else config
        self.emap = emap
        self.config = config
        self.layers = ElevationLayers.build(emap, config.min_clearance_m, config.max_clearance_m, config.clearance_mode)
        self.z_datum = emap.z_min
        """Where the NOE cost measures z from (see :mod:`models.expert.objective`)."""
        self.margin_m = PLANNING_MARGIN_PER_CHECK_STEP * config.max_check_step_m
        """How far inside the band the planner keeps."""
        self._validity = LayerValidity(self.layers, self.margin_m)
        self._floor: ExposureFloor | None = None
        """The last plan's exposure floor, reused while observers and window repeat (the console's case)."""

    def __reduce__(self) -> tuple[Any, ...]:
        return (_rebuild, (self.emap.elevations, self.emap.resolution_m, self.config))

    # -- requests ---------------------------------------------------------------------------

    def resolve(self, start: PoseLike, goal: PoseLike) -> tuple[State, State] | Refusal:
        """Full start and goal states, or the reason the request cannot be flown."""
        sx, sy = _number(start.x, "start x"), _number(start.y, "start y")
        gx, gy = _number(goal.x, "goal x"), _number(goal.y, "goal y")
        toward = math.atan2(gy - sy, gx - sx)
        states = []
        for what, pose, x, y in (("start", start, sx, sy), ("goal", goal, gx, gy)):
            if not self.emap.contains(x, y):
                w, h = self.emap.size_m
                return Refusal(f"{what} ({x:.1f}, {y:.1f}) is outside the map (0..{w:.0f} m, 0..{h:.0f} m)")
            lo, hi = float(self.layers.lower.elevation(x, y)), float(self.layers.upper.elevation(x, y))
            z = 0.5 * (lo + hi) if getattr(pose, "z", None) is None else _number(pose.z, f"{what} z")
            yaw = toward if getattr(pose, "yaw", None) is None else _number(pose.yaw, f"{what} yaw")
            ground = float(self.emap.elevation(x, y))
            if z < ground:
                return Refusal(f"{what} z = {z:.1f} m is under the terrain ({ground:.1f} m) at ({x:.1f}, {y:.1f})")
            if not lo + self.margin_m <= z <= hi - self.margin_m:
                return Refusal(f"{what} z = {z:.1f} m is outside the elevation layers "
                               f"({lo:.1f}..{hi:.1f} m) at ({x:.1f}, {y:.1f})")
            states.append((x, y, z, yaw))
        return states[0], states[1]

    # -- planning ---------------------------------------------------------------------------

    def plan(
        self,
        start: PoseLike,
        goal: PoseLike,
        *,
        time_s: float | None = None,
        seed: int = 0,
        iterations: int | None = None,
        on_progress: Progress | None = None,
        observers: tuple[Observer, ...] = (),
    ) -> PlannedPath:
        """Plan from start to goal within ``time_s`` (default: the configured budget).

        ``seed`` fixes OMPL's sampling; a time budget alone still varies the number of iterations
        with the machine's load, so ``iterations`` (RRT* only: stop after that many) gives a
        reproducible plan.
        ``on_progress(elapsed_s, best_cost)`` is called a few times a second while RRT* runs.
        ``observers`` add the exposure term ``gamma * exposed length`` to the cost (none: the paper's).
        """
        budget = self.config.time_budget_s if time_s is None else _number(time_s, "time budget")
        if budget <= 0:
            raise NoeError(f"time budget must be positive, got {budget}")
        observers = check_observers(self.emap, observers)
        t0 = time.perf_counter()
        resolved = self.resolve(start, goal)
        if isinstance(resolved, Refusal):
            return PlannedPath.infeasible(self.name, resolved.reason, time.perf_counter() - t0)
        _seed_ompl(seed)
        problem = self._problem(*resolved, observers)
        setup, planner = problem.setup, problem.planner
        trace: list[tuple[float, float]] = []
        stop = _termination(planner, t0 + budget, iterations, trace, t0, on_progress)
        setup.solve(stop)
        exact = setup.haveExactSolutionPath()
        if exact and not trace:
            trace.append((time.perf_counter() - t0, setup.getSolutionPath().cost(problem.objective).value()))
        extras: dict[str, Any] = {
            "algorithm": self.config.algorithm,
            "seed": seed,
            "iterations": planner.numIterations() if hasattr(planner, "numIterations") else None,
            "first_solution_s": trace[0][0] if trace else None,
            "cost_trace": trace,
        }
        if not exact:
            limit = f"{iterations} iterations" if _stopped_by_iterations(planner, iterations) else f"{budget:g} s"
            reason = f"no path between the layers found within {limit}"
            return PlannedPath.infeasible(self.name, reason, time.perf_counter() - t0, **extras)
        solution = setup.getSolutionPath()
        extras["cost"] = solution.cost(problem.objective).value()
        states = [solution.getState(i) for i in range(solution.getStateCount())]
        positions, yaws, _ = sample_states(problem.space, states, self.config.step_m)
        check = verify_path(positions, self.emap, self.config, self.layers)
        if check.safe and not check.between_layers:
            positions, check, extras["band_repair_m"] = self._into_band(positions)
        quats = sample_quaternions(positions, yaws)
        extras["verification"] = check
        elapsed = time.perf_counter() - t0
        if not check.ok:
            return PlannedPath.infeasible(self.name, f"the solution {check.describe()}", elapsed, **extras)
        return PlannedPath(self.name, True, positions, quats, elapsed, "", extras)

    def _into_band(self, positions: np.ndarray) -> tuple[np.ndarray, PathVerification, float]:
        """The samples moved back into the band where the curve between two motion checks left it
        (under a ridge of the lower layer sharper than the planning margin covers), and their check.

        The altitude profile is refitted as the map guard fits a policy's (``fit_profile``: the
        smallest change within the climb limit, start and end pinned), so the horizontal curve and
        its turns are the Owen curve's; returns the largest change too.
        """
        from ..flight.flyable import profile_slope
        from ..flight.guard import band, fit_profile

        floor, ceiling = band(self.layers, positions[:, :2], self.margin_m)
        z = fit_profile(arc_length(positions, horizontal=True), positions[:, 2], floor, ceiling,
                        profile_slope(self.config), pin_end=True)
        repaired = np.column_stack([positions[:, :2], z])
        return repaired, verify_path(repaired, self.emap, self.config, self.layers), float(np.abs(z - positions[:, 2]).max())

    def _problem(self, start: State, goal: State, observers: tuple[Observer, ...] = ()) -> _Problem:
        cfg = self.config
        space = owen_space(cfg.turn_radius_m, cfg.owen_climb_rad)
        bounds = ob.RealVectorBounds(3)
        box = self._search_box(start, goal)
        for axis, (low, high) in enumerate(box):
            bounds.setLow(axis, low)
            bounds.setHigh(axis, high)
        space.setBounds(bounds)
        setup = og.SimpleSetup(space)
        setup.setStateValidityChecker(self._validity)
        si = setup.getSpaceInformation()
        si.setStateValidityCheckingResolution(min(cfg.validity_resolution, cfg.max_check_step_m / space.getMaximumExtent()))
        exposure = self.exposure_floor(observers, (box[0][0], box[1][0], box[0][1], box[1][1]))
        objective = NoeObjective(si, cfg, self.z_datum, exposure)
        setup.setOptimizationObjective(objective)
        a, b = space.allocState(), space.allocState()
        for state, (x, y, z, yaw) in ((a, start), (b, goal)):
            state[0], state[1], state[2] = x, y, z
            state.setYaw(yaw)
        setup.setStartAndGoalStates(a, b, cfg.goal_tolerance_m)
        planner = og.RRTstar(si) if cfg.algorithm == "rrtstar" else og.RRTConnect(si)
        planner.setRange(cfg.range_m)
        setup.setPlanner(planner)
        return _Problem(space, setup, objective, planner)

    def exposure_floor(self, observers: tuple[Observer, ...],
                       window: tuple[float, float, float, float]) -> ExposureFloor | None:
        """The exposure term's floor over ``window`` (None without observers or with ``gamma`` 0)."""
        if not observers or self.config.gamma == 0:
            return None
        if self._floor is None or self._floor.observers != observers or self._floor.window != window:
            self._floor = ExposureFloor(self.emap, observers, window, 2.0 * self.config.turn_radius_m)
        return self._floor

    def _search_box(self, start: State, goal: State) -> tuple[tuple[float, float], ...]:
        """(low, high) of x, y, z that RRT* samples: the grown start/goal box and its layer range."""
        w, h = self.emap.size_m
        margin = self.config.search_margin_m
        if margin is None:
            x0, x1, y0, y1 = 0.0, w, 0.0, h
        else:
            x0, x1 = max(0.0, min(start[0], goal[0]) - margin), min(w, max(start[0], goal[0]) + margin)
            y0, y1 = max(0.0, min(start[1], goal[1]) - margin), min(h, max(start[1], goal[1]) + margin)
        res = self.emap.resolution_m
        rows = slice(int(y0 // res), int(math.ceil(y1 / res)) + 1)
        cols = slice(int(x0 // res), int(math.ceil(x1 / res)) + 1)
        z0 = float(self.layers.lower.elevations[rows, cols].min())
        z1 = float(self.layers.upper.elevations[rows, cols].max())
        return (x0, x1), (y0, y1), (z0, z1)

@dataclass
class _Problem:
    """One request's OMPL objects, kept alive together until its solution has been sampled."""

    space: ob.OwenStateSpace
    setup: og.SimpleSetup
    objective: NoeObjective
    planner: ob.Planner


def _rebuild(elevations: np.ndarray, resolution_m: float, config: ExpertConfig) -> ExpertPlanner:
    return ExpertPlanner(ElevationMap(elevations, resolution_m), config)


def _seed_ompl(seed: int) -> None:
    """Seed OMPL's generator before this plan's samplers are made (OMPL rejects seed 0: use seed + 1).

    OMPL logs an error when reseeding after its first random numbers, but still reseeds: every
    generator made afterwards (this plan's samplers) draws from the new seed (tested). Logs stay at
    errors only: RRT*'s warning about the asymmetric Owen space would print on every plan.
    """
    if seed < 0:
        raise NoeError(f"seed must be non-negative, got {seed}")
    ou.setLogLevel(ou.LOG_NONE)
    ou.RNG.setSeed(int(seed) + 1)
    ou.setLogLevel(ou.LOG_ERROR)


def _termination(
    planner: ob.Planner,
    deadline: float,
    iterations: int | None,
    trace: list[tuple[float, float]],
    t0: float,
    on_progress: Progress | None,
) -> ob.PlannerTerminationCondition:
    """Stop at the deadline or after ``iterations``; record (seconds, best cost) as RRT* improves.

    RRT* hands its solution to the problem definition only when ``solve`` returns, so progress is
    read from the planner's ``bestCost`` (infinite until a first solution); RRT-Connect stops at
    its first solution, which ``plan`` records.
    """
    anytime = hasattr(planner, "bestCost")
    last_report = [t0]

    def done() -> bool:
        now = time.perf_counter()
        if anytime:
            cost = planner.bestCost().value()
            if math.isfinite(cost) and (not trace or cost < trace[-1][1]):
                trace.append((now - t0, cost))
        if on_progress is not None and now - last_report[0] >= PROGRESS_PERIOD_S:
            last_report[0] = now
            on_progress(now - t0, trace[-1][1] if trace else None)
        if _stopped_by_iterations(planner, iterations):
            return True
        return bool(now >= deadline)

    return ob.PlannerTerminationCondition(done)


def _stopped_by_iterations(planner: ob.Planner, iterations: int | None) -> bool:
    """Whether the iteration limit, not the time budget, ended the search."""
    return iterations is not None and hasattr(planner, "numIterations") and planner.numIterations() >= iterations
