"""Simulated flights: a vehicle follows its plan at cruise speed and re-plans as it goes.

With a policy the flight is the receding-horizon rollout of ``models.flight`` (the same routine
that answers ``mode: rollout`` plan requests and ``noe evaluate --receding-horizon``): at each
re-plan the server renders the cameras at the vehicle's pose (facing the goal, roll = pitch = 0, as
in training), the request's guard checks and repairs the plan, and the vehicle flies the committed
part (30 m), verified against the map before it is flown. With the expert it plans once, with the
whole map, and flies that path.

A flight never flies under the terrain: a step the independent check finds unsafe is not flown,
whatever the guard. The vehicle then climbs into the band on a circle at its turn radius and holds
there (or, if even that circle is not safe, holds where it is), and the flight ends saying why.

Simulated time stops while a plan is being made (poses resume from where the vehicle was), so the
published trajectory does not depend on how loaded the server is. Poses go out at ``rate_hz`` of
simulated time, ``time_scale`` times faster than real time, numbered without gaps; the last has
``done = True`` and says why the flight ended. Between two poses a flight waits on the manager's
stop event, so shutdown ends every flight at once, however slow its replay.

What one flight may cost is bounded before it starts, from the straight line start to goal (the
least it can fly): at most :data:`MAX_FLIGHT_POSES` poses and :data:`MAX_FLIGHT_S` of wall-clock
time; the schema bounds speed, rate and time scale on their own.
"""

from __future__ import annotations

import concurrent.futures as cf
import itertools
import threading
import time
import uuid
from collections.abc import Callable
from typing import Any

import numpy as np

from models.expert.verification import verify_path
from models.flight import RolloutResult, holding_circle
from models.path import PlannedPath
from terrains.camera import euler_from_quaternion, quaternion_from_euler
from terrains.polyline import arc_length, densify, points_at

from .messages import (
    FlightRequest,
    GoalPoint,
    Message,
    PlanReply,
    PlanRequest,
    StartPose,
    VehiclePlan,
    VehiclePose,
)
from .service import PlanningService, RequestError, ResolvedPlan

MAX_FLIGHTS = 16
"""Vehicles flying at once; more are refused."""
MAX_FLIGHT_POSES = 100_000
"""Most poses a flight may publish (about 20 MB of JSON): 20 Hz at 5 m/s over 25 km, or 200 Hz at
0.5 m/s over 250 m. Each plan's stretch is interpolated at the pose spacing, so this also bounds memory."""
MAX_FLIGHT_S = 3600.0
"""Longest flight in wall-clock time: an hour holds one of the :data:`MAX_FLIGHTS` slots long enough."""

Publish = Callable[[str, Message], None]
"""Sends a message on ``<prefix>/<suffix>``; given the suffix (``vehicle/<id>/pose``) and the message."""


class FlightManager:
    """Starts flights in their own threads and stops them all on shutdown."""

    def __init__(self, service: PlanningService, publish: Publish) -> None:
        self.service = service
        self._publish = publish
        self._stop = threading.Event()
        self._threads: dict[str, threading.Thread] = {}
        self._lock = threading.Lock()

    def start(self, request: FlightRequest) -> str:
        """Validate, start the vehicle, return its id; a bad request is a :class:`RequestError`."""
        job = self.service.resolve(request)  # speed, rate and time scale are bounded by the schema
        speed = request.speed_mps or self.service.expert_config.cruise_speed_mps
        check_cost(float(np.hypot(*(job.goal[:2] - job.start[:2]))), speed, request.rate_hz, request.time_scale)
        with self._lock:
            self._threads = {k: t for k, t in self._threads.items() if t.is_alive()}
            if len(self._threads) >= MAX_FLIGHTS:
                raise RequestError(f"{MAX_FLIGHTS} vehicles are flying already; try again later", 503)
            vehicle_id = uuid.uuid4().hex[:8]
            flight = _Flight(self, vehicle_id, job, speed, request)
            thread = threading.Thread(target=flight.run, name=f"noe-flight-{vehicle_id}", daemon=True)
            self._threads[vehicle_id] = thread
            self.service.flights_active = len(self._threads)
            thread.start()
        return vehicle_id

    def publish(self, suffix: str, message: Message) -> None:
        self._publish(suffix, message)

    def finished(self) -> None:
        with self._lock:
            self.service.flights_active = sum(t.is_alive() and t is not threading.current_thread()
                                              for t in self._threads.values())

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def wait(self, seconds: float) -> bool:
        """Sleep ``seconds``, or less if the flights are told to stop; whether they are."""
        return self._stop.wait(seconds)

    def stop(self) -> None:
        """Tell every flight to end at its next step (with a final ``done`` pose); returns at once."""
        self._stop.set()

    def close(self, timeout_s: float = 10.0) -> None:
        """Stop every flight and wait for the threads, ``timeout_s`` for them all."""
        self.stop()
        deadline = time.monotonic() + timeout_s
        for thread in list(self._threads.values()):
            thread.join(max(0.0, deadline - time.monotonic()))


class _Flight:
    """One vehicle: plan, fly part of it publishing poses, repeat."""

    def __init__(self, manager: FlightManager, vehicle_id: str, job: ResolvedPlan, speed: float,
                 request: FlightRequest) -> None:
        self.manager = manager
        self.vehicle_id = vehicle_id
        self.job = job
        self.step_m = speed / request.rate_hz
        self.period_s = 1.0 / (request.rate_hz * request.time_scale)
        self.dt = 1.0 / request.rate_hz
        self.timeout_s = request.timeout_s
        self.seq = itertools.count()
        self.plan_seq = itertools.count()
        self.t = 0.0
        self.position = job.start.astype(np.float64)
        self.quaternion = travel_quaternion(job.start, job.goal)

    def run(self) -> None:
        reason = "reached goal"
        try:
            self._pose()
            reason = self._fly_expert() if self.job.planner == "expert" else self._fly_policy()
        except Exception as exc:  # noqa: BLE001 (a flight thread must always publish its end)
            reason = "server shutting down" if self.manager.stopping else f"stopped: {exc}"
        finally:
            self._pose(done=True, reason=reason)
            self.manager.finished()

    def _fly_expert(self) -> str:
        service = self.manager.service
        x, y, z = map(float, self.job.start)
        request = PlanRequest("expert", StartPose(x, y, z, yaw=self.job.start_yaw),
                              GoalPoint(*map(float, self.job.goal)), timeout_s=self.timeout_s, seed=self.job.seed)
        reply = service.plan(request)
        self._announce(reply)
        if not reply.feasible:
            return f"no plan: {reply.reason}"
        return self._follow(np.asarray(reply.waypoints)) or "reached goal"

    def _fly_policy(self) -> str:
        """The rollout, one committed step at a time; an unsafe step is not flown (the vehicle holds)."""
        service = self.manager.service
        name, guard = self.job.planner, self.job.guard
        rollout = service.rollout(name, guard, plan_at=self._plan_at)
        run = rollout.start(self.position, self.job.goal)
        for step in run:
            result = RolloutResult(PlannedPath(name, step.safe, step.positions, step.quaternions_wxyz, 0.0),
                                   step.raw, [step], step.final, check=step.check)
            self._announce(service.reply_for(uuid.uuid4().hex[:12], result.path, check=result.check,
                                             **service.rollout_extras(result, "rollout", guard)))
            if step.crashed or not step.safe and guard != "none":
                return self._hold(f"no safe plan: step {step.index + 1} {step.check.unsafe_reason()}")
            stop = self._follow(step.positions)
            if stop:
                return stop
        return "reached goal" if run.reached_goal else self._hold(run.reason)

    def _plan_at(self, position: np.ndarray, goal: np.ndarray) -> tuple[Any, Any, Any, float]:
        """One policy plan on the policy pool (flights must not render on their own thread)."""
        future = self.manager.service.submit_policy_plan(self.job.planner, position, goal)
        wait_s = self.timeout_s or 30.0
        try:
            return future.result(timeout=wait_s)
        except cf.TimeoutError:
            future.cancel()
            raise RequestError(f"the {self.job.planner} plan took longer than {wait_s:g} s") from None

    def _hold(self, reason: str) -> str:
        """Climb into the band on a circle at the turn radius and hold there, if that circle is
        safe; else hold where the vehicle is. Returns the flight's final reason."""
        service = self.manager.service
        x, y, z = self.position
        middle = float(service.layers.middle(x, y))
        _, _, yaw = euler_from_quaternion(self.quaternion)
        positions, _ = holding_circle(self.position, yaw, middle - z, service.expert_config)
        if verify_path(positions, service.emap, service.expert_config, service.layers).safe:
            stop = self._follow(positions[1:])
            if stop:
                return stop
            return f"{reason}; climbed to {self.position[2]:.1f} m and holding"
        return f"{reason}; holding at ({x:.1f}, {y:.1f}, {z:.1f})"

    def _follow(self, positions: np.ndarray) -> str:
        """Fly along ``positions``; a non-empty return ends the flight."""
        dense = densify(np.vstack([self.position, positions]), self.step_m)
        arc = arc_length(dense)
        end = arc[-1]
        emap = self.manager.service.emap
        marks = np.arange(self.step_m, end, self.step_m)
        for s in np.append(marks, end) if end > 1e-9 else marks:  # end exactly where the path ends
            if self.manager.stopping:
                return "server shutting down"
            point = points_at(dense, arc, s)
            heading = travel_quaternion(self.position, point)
            self.position, self.quaternion = point, heading
            self.t += self.dt
            ground = float(emap.elevation(point[0], point[1]))
            if point[2] <= ground:
                return f"hit the terrain at ({point[0]:.1f}, {point[1]:.1f})"
            self._pose()
            if self.manager.wait(self.period_s):
                return "server shutting down"
        return ""

    def _pose(self, done: bool = False, reason: str = "") -> None:
        self.manager.publish(f"vehicle/{self.vehicle_id}/pose", VehiclePose(
            self.vehicle_id, next(self.seq), round(self.t, 6), self.position.tolist(),
            np.asarray(self.quaternion, dtype=np.float64).tolist(), done, reason))

    def _announce(self, reply: PlanReply) -> None:
        self.manager.publish(f"vehicle/{self.vehicle_id}/plan",
                             VehiclePlan(self.vehicle_id, next(self.plan_seq), round(self.t, 6), reply))


def check_cost(distance_m: float, speed_mps: float, rate_hz: float, time_scale: float) -> None:
    """Refuse a flight of ``distance_m`` (the straight line: its least) that would publish more than
    :data:`MAX_FLIGHT_POSES` poses or last more than :data:`MAX_FLIGHT_S` of wall-clock time."""
    poses = distance_m * rate_hz / speed_mps
    if poses > MAX_FLIGHT_POSES:
        raise RequestError(f"the flight would publish at least {poses:,.0f} poses ({distance_m:.0f} m x {rate_hz:g} Hz "
                           f"/ {speed_mps:g} m/s), over the limit of {MAX_FLIGHT_POSES:,}: fly faster or lower rate_hz")
    wall_s = distance_m / speed_mps / time_scale
    if wall_s > MAX_FLIGHT_S:
        raise RequestError(f"the flight would take at least {wall_s:,.0f} s ({distance_m:.0f} m / {speed_mps:g} m/s / "
                           f"time_scale {time_scale:g}), over the limit of {MAX_FLIGHT_S:g} s: raise time_scale or speed_mps")


def travel_quaternion(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Attitude flying from ``a`` to ``b``: yaw and flight-path pitch of the segment, no roll."""
    d = np.asarray(b, dtype=np.float64) - np.asarray(a, dtype=np.float64)
    return quaternion_from_euler(0.0, float(np.arctan2(d[2], np.hypot(d[0], d[1]))), float(np.arctan2(d[1], d[0])))
