"""Simulated flights: a vehicle follows its plan at cruise speed and re-plans as it goes.

With a policy the flight is the receding-horizon rollout of ``models.flight`` (the same routine
that answers ``mode: rollout`` plan requests and ``noe evaluate --receding-horizon``): at each
re-plan the server renders the cameras at the vehicle's pose (facing the goal, roll = pitch = 0, as
in training), the request's guard checks and repairs the plan, and the vehicle flies the committed
part (30 m), verified against the map before it is flown. With the expert it plans once, with the
whole map, and flies that path.

A flight's policy is the one a plan request for its vehicle would get (the pair trained for it, else
one whose world scales to it: ``server.vehicles``), and it flies a vehicle that is its training world
scaled by k as a plan request does: each step (render, policy, guard, flyable curves, its 30 m committed) is made in that
world's frame, from the pose divided by k, and multiplied back (``models.flight.scaled``). The flight
itself stays at true size with the vehicle's own limits: the model, the wind, the independent check
of every step, the tube and the backup loiters.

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
import math
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from models.config import ExpertConfig
from models.flight import RolloutResult, RolloutStep
from models.flight.closed_loop import (
    Candidate,
    ClosedLoop,
    FlightSettings,
    Proposer,
    expert_stretch_m,
    path_headings,
    path_proposer,
    planning_limits,
    tube_layer,
)
from models.flight.fixed_wing import AircraftState, Wind
from models.flight.gatekeeper import Loiter
from models.flight.scaled import flight_proposer, frame_limits, unscaled
from models.path import PlannedPath
from terrains.camera import quaternion_from_euler
from terrains.elevation_map import ElevationMap
from terrains.errors import NoeError

from .clients import FLIGHTS_PER_CLIENT, ClientLimit
from .errors import RequestError
from .messages import (
    BackupLoiter,
    FlightRequest,
    GoalPoint,
    Message,
    PlanReply,
    PlanRequest,
    StartPose,
    VehiclePlan,
    VehiclePose,
)
from .policy_runner import PolicyRunner
from .resolve import ResolvedPlan
from .service import PlanningService
from .vehicles import VehicleWorld

MODEL_STEP_S = 0.05
"""Longest step of the vehicle model; poses are published every so many steps."""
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
        self._tubes: dict[str, ElevationMap] = {}
        self.per_client = ClientLimit("vehicles flying", FLIGHTS_PER_CLIENT)

    def start(self, request: FlightRequest, client: str | None = None) -> str:
        """Validate, start the vehicle, return its id; a bad request is a :class:`RequestError`,
        and so is one more flight than :data:`MAX_FLIGHTS`, or than ``client``'s
        :data:`~server.clients.FLIGHTS_PER_CLIENT` (``None``: no per-client limit)."""
        job = self.service.resolve(request)  # speed, rate and time scale are bounded by the schema
        world = self.service.vehicles.world(job.vehicle)
        speed = request.speed_mps or world.expert.cruise_speed_mps
        check_cost(float(np.hypot(*(job.goal[:2] - job.start[:2]))), speed, request.rate_hz, request.time_scale)
        vehicle = replace(world.expert, cruise_speed_mps=speed)
        settings = flight_settings(request)
        try:
            settings.wind.check_against(speed)
        except NoeError as exc:
            raise RequestError(str(exc)) from None
        if job.planner == "expert":
            runner, k = self.service.runner, 1.0
        else:  # the policy a plan request for this vehicle gets, in its frame; a vehicle none flies: a 400
            runner, k = self.service.policy_frame(job.planner, world)
        with self._lock:
            self._threads = {v: t for v, t in self._threads.items() if t.is_alive()}
            if len(self._threads) >= MAX_FLIGHTS:
                raise RequestError(f"{MAX_FLIGHTS} vehicles are flying already; try again later", 503)
            self.per_client.acquire(client)
            vehicle_id = uuid.uuid4().hex[:8]
            flight = _Flight(self, vehicle_id, job, world, vehicle, settings, request, client, (runner, k))
            thread = threading.Thread(target=flight.run, name=f"noe-flight-{vehicle_id}", daemon=True)
            self._threads[vehicle_id] = thread
            self.service.flights_active = len(self._threads)
            thread.start()
        return vehicle_id

    def publish(self, suffix: str, message: Message) -> None:
        self._publish(suffix, message)

    def tube(self, world: VehicleWorld) -> ElevationMap:
        """The terrain's tracking-tube layer for ``world``'s vehicle (``models.flight.closed_loop.tube_layer``),
        built once."""
        with self._lock:
            if world.name not in self._tubes:
                self._tubes[world.name] = tube_layer(self.service.emap, world.expert)
            return self._tubes[world.name]

    def finished(self, client: str | None) -> None:
        self.per_client.release(client)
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
    """One vehicle: the fixed-wing model flying what the gatekeeper commits, publishing its poses."""

    def __init__(self, manager: FlightManager, vehicle_id: str, job: ResolvedPlan, world: VehicleWorld,
                 vehicle: ExpertConfig, settings: FlightSettings, request: FlightRequest, client: str | None,
                 frame: tuple[PolicyRunner, float]) -> None:
        self.manager = manager
        self.client = client
        self.vehicle_id = vehicle_id
        self.job = job
        self.world = world
        """The vehicle profile flown, its layers over the terrain."""
        self.vehicle = vehicle
        """The limits flown with (the profile's, at the request's speed)."""
        self.settings = settings
        self.publish_every = round(1.0 / (request.rate_hz * settings.dt_s))
        self.period_s = 1.0 / (request.rate_hz * request.time_scale)
        self.timeout_s = request.timeout_s
        self.seq = itertools.count()
        self.plan_seq = itertools.count()
        self.steps = 0
        self.t = 0.0
        self.position = job.start.astype(np.float64)
        self.quaternion = quaternion_from_euler(0.0, 0.0, self.start_yaw)
        self.cross_track_m = 0.0
        self.backup: Loiter | None = None
        self.interventions = 0
        self.runner, self.k = frame
        """The policies' runner of the world the policy plans in, and its scale (1: this terrain itself)."""

    @property
    def start_yaw(self) -> float:
        return float(np.arctan2(*(self.job.goal[1::-1] - self.job.start[1::-1])))

    def run(self) -> None:
        reason = "reached goal"
        try:
            reason = self._fly()
        except Exception as exc:  # noqa: BLE001 (a flight thread must always publish its end)
            reason = "server shutting down" if self.manager.stopping else f"stopped: {exc}"
        finally:
            if self.steps == 0:  # it never took off: its start, then its end there
                self._pose()
            self._pose(done=True, reason=reason)
            self.manager.finished(self.client)

    def _fly(self) -> str:
        service = self.manager.service
        layers = self.world.layers
        loop = ClosedLoop(service.emap, layers, self.vehicle, self.settings, on_pose=self._on_pose,
                          on_plan=self._on_plan, on_intervention=self._on_intervention,
                          stopping=lambda: self.manager.stopping, tube=self.manager.tube(self.world))
        if self.job.planner == "expert":
            x, y, z = map(float, self.job.start)
            request = PlanRequest("expert", StartPose(x, y, z, yaw=self.job.start_yaw),
                                  GoalPoint(*map(float, self.job.goal)), timeout_s=self.timeout_s, seed=self.job.seed,
                                  vehicle=self.world.name)
            reply = service.plan(request)
            self._announce(reply)
            if not reply.feasible:
                return f"no plan: {reply.reason}"
            path = np.asarray(reply.waypoints, dtype=np.float64)
            propose = path_proposer(path, service.emap, layers, self.vehicle, self.settings.wind,
                                    expert_stretch_m(self.vehicle, service.runner.rollout_config.execute_m))
            return loop.fly(path[0], float(path_headings(path)[0]), propose).reason
        return loop.fly(self.position, self.start_yaw, self._policy_proposer()).reason

    def _policy_proposer(self) -> Proposer:
        """The policy's steps for this vehicle: on this terrain, or for a vehicle that is the policy's
        world scaled by k, made in that world's frame and flown at true size (``models.flight.scaled``)."""
        job, k = self.job, self.k
        limits = planning_limits(self.vehicle, self.settings.wind)
        expert = limits if unscaled(k) else frame_limits(self.runner.expert_config, limits, k)
        rollout = self.runner.rollout(job.planner, job.guard, plan_at=self._plan_at, expert=expert)
        return flight_proposer(rollout, job.start, job.goal, k, self.manager.service.emap, self.world.layers,
                               self.vehicle)

    def _plan_at(self, position: np.ndarray, goal: np.ndarray) -> tuple[Any, Any, Any, float]:
        """One policy plan on the policy pool (flights must not render on their own thread)."""
        future = self.runner.submit_policy_plan(self.job.planner, position, goal)
        wait_s = self.timeout_s or 30.0
        try:
            return future.result(timeout=wait_s)
        except cf.TimeoutError:
            future.cancel()
            raise RequestError(f"the {self.job.planner} plan took longer than {wait_s:g} s") from None

    def _on_pose(self, t: float, state: AircraftState, cross_track_m: float, backup: Loiter | None) -> None:
        """Take-off and every model step; take-off and every ``publish_every``-th step are published,
        paced by the time scale."""
        self.t, self.position, self.cross_track_m, self.backup = t, state.position.copy(), cross_track_m, backup
        self.quaternion = quaternion_from_euler(state.bank_rad, state.flight_path_rad, state.course)
        self.steps += 1
        if (self.steps - 1) % self.publish_every:
            return
        if (self.steps - 1) // self.publish_every > MAX_FLIGHT_POSES:
            raise RequestError(f"the flight reached the limit of {MAX_FLIGHT_POSES:,} poses")
        self._pose()
        self.manager.wait(self.period_s)

    def _on_plan(self, candidate: Candidate) -> None:
        """A committed policy step, announced as ``noe/plan`` would answer it (the expert's path was)."""
        step = candidate.plan
        if not isinstance(step, RolloutStep):
            return
        service, name, guard = self.manager.service, self.job.planner, self.job.guard
        result = RolloutResult(PlannedPath(name, step.safe, step.positions, step.quaternions_wxyz, 0.0),
                               step.raw, [step], step.final, check=step.check)
        self._announce(service.replies.plan_reply(uuid.uuid4().hex[:12], result.path, check=result.check,
                                                  world=self.world, policy_scale=None if unscaled(self.k) else self.k,
                                                  **service.replies.rollout_extras(result, "rollout", guard)))

    def _on_intervention(self, reason: str) -> None:
        self.interventions += 1

    def _pose(self, done: bool = False, reason: str = "") -> None:
        ended_on_it = not done or reason.startswith("loitering")
        backup = BackupLoiter(**self.backup.to_wire()) if self.backup is not None and ended_on_it else None
        self.manager.publish(f"vehicle/{self.vehicle_id}/pose", VehiclePose(
            self.vehicle_id, next(self.seq), round(self.t, 6), self.position.tolist(),
            np.asarray(self.quaternion, dtype=np.float64).tolist(), done, reason, round(self.cross_track_m, 4),
            backup, self.interventions))

    def _announce(self, reply: PlanReply) -> None:
        self.manager.publish(f"vehicle/{self.vehicle_id}/plan",
                             VehiclePlan(self.vehicle_id, next(self.plan_seq), round(self.t, 6), reply))


def flight_settings(request: FlightRequest) -> FlightSettings:
    """The model's conditions for a request: its wind and pose noise, and a step that divides the
    time between two published poses into pieces of at most ``MODEL_STEP_S``."""
    spec = request.wind
    wind = Wind() if spec is None else Wind(spec.east_mps, spec.north_mps, spec.gust_mps, spec.seed)
    period = 1.0 / request.rate_hz
    return FlightSettings(wind=wind, pose_noise_m=request.pose_noise_m, noise_seed=wind.seed,
                          dt_s=period / math.ceil(period / MODEL_STEP_S - 1e-9))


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
