"""The planning service: terrain, expert and policies behind one ``plan`` call, with no transport.

zenoh and HTTP are thin adapters around :class:`PlanningService`; both call :meth:`plan_payload`
from their own threads and turn :class:`RequestError` into an error reply.

Concurrency (why it looks like this):

- The expert's ``solve()`` holds the GIL for its whole budget (docs/CONVENTIONS.md, "Traps"), so it runs in a process
  pool (``expert_workers`` processes, each building its :class:`models.expert.planner.ExpertPlanner` once).
  A request waits at most its budget plus ``EXPERT_GRACE_S``; if the pool is busy longer, it gets
  a timeout error and its job is cancelled if it has not started.
- Policy plans (render two cameras, one forward pass) run in their own thread pool, so they never
  queue behind an expert. Their cameras are rendered by a :class:`terrains.render_pool.RenderPool`
  per camera configuration: ``render_workers`` renderer processes (default one per core), each
  with its own GL context, lent to the policy threads in turn, so that renders run in parallel
  while inference runs on the policy threads (onnxruntime and torch release the GIL). With
  ``render_workers=0`` the policy threads render in this process, one at a time (a
  :class:`terrains.render_pool.SerialRenderer`: llvmpipe segfaults with two threads rendering), as
  the server did before the pool; the serving benchmark compares the two.
- Software rendering dominates a policy plan (about 13 ms for the two cameras against 2-6 ms of
  inference). The server renders with the same :class:`~terrains.rendering.TerrainRenderer` as
  ``noe collect`` (same scene, texture, culling), with its level of detail set by
  :mod:`server.render_detail`: as coarse as the map allows while every height stays within one
  pixel of the full-resolution mesh. ``render_mode="training"`` uses the training setting,
  ``"full"`` every visible cell.
- Policies run on onnxruntime by default (``policy_backend="onnx"``): a checkpoint is served from
  its ONNX export (:mod:`models.policy.onnx_cache`), so the server needs no torch; ``"torch"``
  runs the checkpoint on torch, for comparison.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import re
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np

from models.config import PRESETS, ExpertConfig
from models.expert.verification import PathVerification, verify_path
from models.flight import PlanAt, Repairs, Rollout, RolloutConfig, RolloutResult, RolloutStep
from models.mission import MEDIA_TYPES, export_mission
from models.path import PlannedPath, Waypoint
from models.policy.inference import BACKENDS, PolicyBackend, PolicyPlanner
from models.policy.onnx_cache import SHIPPED_CHECKPOINTS as SHIPPED_CHECKPOINTS
from terrains import ElevationLayers, ElevationMap, Observer, TerrainSplit, check_observers, terrain_id
from terrains.errors import NoeError
from terrains.geo import path_geo, point_xyz
from terrains.render_pool import Renderer, RenderError, RenderTimeout, default_workers, make_renderer

from .images import encode_depth_png, encode_png
from .messages import (
    MAX_MISSION_BYTES,
    MAX_REQUEST_BYTES,
    PLANNERS,
    ExposureReply,
    GoalPoint,
    GuardName,
    Health,
    MessageError,
    MissionRequest,
    Mode,
    PayloadTooLarge,
    PlanImages,
    Planner,
    PlanProgress,
    PlanRepairs,
    PlanReply,
    PlanRequest,
    StartPose,
    TerrainReply,
    check_bounds,
)
from .metrics import Metrics
from .scaleout import new_server_id

EXPERT_GRACE_S = 15.0
"""Beyond its budget, how long an expert request may take (worker start, layers, sampling the path)."""
CEILING_LAYERS = 10.0
"""A start or goal may be at most this many upper elevation layers (10 x 15 m) above the map's
highest point: far above anything nap-of-the-earth, and low enough that every number in a plan
stays an ordinary float."""
POLICY_TIMEOUT_S = 10.0
"""Default budget of a policy answer: a 300 m rollout takes about a second, one plan tens of ms."""
ROLLOUT_GRACE_S = 5.0
"""Beyond its budget, how long a policy answer may take: the rollout stops itself at the budget and
returns what it has, so this only bounds a queue of other plans ahead of it."""
REQUEST_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")
"""A client-chosen request id names a zenoh key: letters, digits, ``-`` and ``_`` only."""

Progress = Callable[[PlanProgress], None]
"""Receives a policy rollout's progress after each plan (the zenoh transport publishes it)."""


RenderMode = Literal["subpixel", "training", "full"]
"""Policy cameras: mesh detail within a pixel of the map (default), the training renderer's, or every cell."""


class RequestError(NoeError):
    """A request that cannot be answered; ``status`` is the HTTP status it maps to."""

    def __init__(self, message: str, status: int = 400) -> None:
        super().__init__(message)
        self.status = status

    @classmethod
    def of(cls, exc: MessageError) -> RequestError:
        """A payload the schema refused: 413 when it is too large, else 400."""
        return cls(str(exc), 413 if isinstance(exc, PayloadTooLarge) else 400)


SHUTTING_DOWN = "the planning server is shutting down"
"""The 503 that requests in flight (and any that arrive) get once :meth:`PlanningService.close` runs."""


@dataclass(frozen=True)
class ResolvedPlan:
    """A request turned into world coordinates, ready for a planner."""

    planner: str
    start: np.ndarray
    """(3,) world start, z resolved."""
    goal: np.ndarray
    """(3,) world goal, z resolved."""
    start_yaw: float | None
    timeout_s: float
    include_images: bool
    seed: int
    observers: tuple[Observer, ...] = ()
    """Who the path hides from: the reply's exposure is measured against them, the expert plans with them."""
    mode: Mode = "rollout"
    """Policies: ``rollout`` or ``single``."""
    guard: GuardName = "map"
    """Policies: ``map``, ``onboard`` or ``none``."""
    request_id: str | None = None
    """The client's id, if it chose one."""


class PlanningService:
    """Holds one terrain, the expert pool and the loaded policies; answers plan requests."""

    def __init__(self, emap: ElevationMap, *, expert: ExpertConfig | None = None,
                 policies: dict[str, str | Path] | None = None, expert_workers: int = 1,
                 policy_workers: int | None = None, render_workers: int | None = None,
                 render_threads: int | None = 0, prefix: str = "noe",
                 render_mode: RenderMode = "subpixel", policy_backend: PolicyBackend = "onnx") -> None:
        """``render_workers``: renderer processes per camera (``None``: one per core; 0: render in
        this process, one at a time); ``render_threads``: llvmpipe's threads in each (0: none beside
        the renderer's own; ``None``: llvmpipe's default). ``policy_workers``: policy threads (``None``: two per renderer
        process, at least 2, so that every renderer has the next job waiting)."""
        if policy_backend not in BACKENDS:
            raise NoeError(f"policy backend must be onnx or torch, got {policy_backend!r}")
        self.emap = emap
        self.policy_backend = policy_backend
        """What runs the policies: onnxruntime (default, no torch) or torch."""
        self.render_mode = render_mode
        self.lod_pixels = _lod_pixels(emap, render_mode)
        """The policy renderers' level of detail (see :mod:`server.render_detail`)."""
        self.terrain_id = terrain_id(emap)
        self.prefix = prefix
        self.server_id = new_server_id()
        """Names this server in health and plan replies and in its own keys (``server.scaleout``)."""
        self.metrics = Metrics()
        self.flights_active = 0
        """Set by the flight manager; reported in health."""
        self._started = time.monotonic()
        self.missing: dict[str, str] = {}
        self.policies: dict[str, PolicyPlanner] = {}
        for name, path in (policies or {}).items():
            self._load_policy(name, Path(path))
        first = next(iter(self.policies.values()), None)
        self.preset = first.config.preset if first is not None else None
        self.expert_config = expert or (first.config.expert if first is not None else PRESETS["lite"].expert)
        self.layers = ElevationLayers.build(emap, self.expert_config.min_clearance_m,
                                            self.expert_config.max_clearance_m, self.expert_config.clearance_mode)
        self._expert_workers = expert_workers
        self._expert_pool: cf.ProcessPoolExecutor | None = None
        self._expert_lock = threading.Lock()
        self._start_expert_pool()
        self.render_workers = default_workers() if render_workers is None else render_workers
        """Renderer processes per camera (0: policies render in this process, one at a time)."""
        self.render_threads = render_threads
        """llvmpipe threads per renderer process (``terrains.render_pool.RenderPool``)."""
        self._renderers = self._start_renderers(self.render_workers)
        """One renderer (pool) per camera configuration of the loaded policies."""
        self._policy_workers = policy_workers or max(2, 2 * self.render_workers)
        self._policy_pool = cf.ThreadPoolExecutor(self._policy_workers, thread_name_prefix="noe-policy")
        self.closed = False
        """Set by :meth:`close`: every request from then on is a 503."""
        self.rollout_config = RolloutConfig()
        """How policy rollouts fly their plans (``models.flight.RolloutConfig``)."""

    # -- set-up -----------------------------------------------------------------------------

    def _load_policy(self, name: str, path: Path) -> None:
        if not path.exists():
            self.missing[name] = f"no checkpoint at {path}"
            return
        try:
            policy = PolicyPlanner.load(path, backend=self.policy_backend)
        except NoeError as exc:
            self.missing[name] = f"checkpoint {path} refused: {exc}"
            return
        if policy.method != name:
            self.missing[name] = f"checkpoint {path} was trained as {policy.method!r}, not {name!r}"
            return
        self.policies[name] = policy

    def _start_expert_pool(self) -> None:
        try:
            import models.expert.planner  # noqa: F401  (fail here, not in a worker)
        except ImportError as exc:
            self.missing["expert"] = f"the expert cannot be imported: {exc}"
            return
        ctx = multiprocessing.get_context("spawn")  # no fork of a process with zenoh/GL threads
        self._expert_pool = cf.ProcessPoolExecutor(
            self._expert_workers, mp_context=ctx, initializer=_init_expert_worker,
            initargs=(np.asarray(self.emap.elevations), self.emap.resolution_m, self.expert_config))
        self._expert_pool.submit(_expert_worker_ready)  # start the workers now, not on the first request

    def _start_renderers(self, workers: int) -> dict[Any, Renderer]:
        renderers: dict[Any, Renderer] = {}
        try:
            for policy in self.policies.values():
                camera = policy.config.camera
                if camera not in renderers:
                    renderers[camera] = make_renderer(self.emap, camera, lod_pixels=self.lod_pixels, workers=workers,
                                                      render_threads=self.render_threads)
        except BaseException:
            for renderer in renderers.values():
                renderer.close()
            self.close_expert_pool()
            raise
        return renderers

    def warm_up(self) -> None:
        """Build every policy thread's renderers and run each policy once, so that the first request
        does not pay for GL set-up and torch's first call (seconds, against milliseconds a plan)."""
        if not self.policies:
            return
        barrier = threading.Barrier(self._policy_workers)
        size_x, size_y = self.emap.size_m
        start, goal = np.array([0.25 * size_x, 0.5 * size_y]), np.array([0.75 * size_x, 0.5 * size_y])
        start3 = np.append(start, self.layers.middle(*start))
        goal3 = np.append(goal, self.layers.middle(*goal))

        def warm() -> None:
            for name in self.policies:
                self.policy_plan(name, start3, goal3)
            barrier.wait(timeout=120)  # hold this thread so that the next job starts another

        for future in [self._policy_pool.submit(warm) for _ in range(self._policy_workers)]:
            future.result()

    @property
    def planners(self) -> list[Planner]:
        """Planners that can answer now."""
        loaded: list[Planner] = [] if "expert" in self.missing else ["expert"]
        return loaded + [name for name in PLANNERS if name in self.policies]

    # -- queries ----------------------------------------------------------------------------

    def health(self) -> Health:
        from importlib.metadata import PackageNotFoundError, version

        try:
            noe_version = version("noe")
        except PackageNotFoundError:
            noe_version = "unknown"
        geo = self.emap.geo
        place: dict[str, Any] = {} if geo is None else {"crs": geo.crs_label,
                                                        "bounds_lonlat": list(geo.bounds_lonlat(self.emap.size_m))}
        return Health(noe_version, self.planners, dict(self.missing), self.terrain_id, list(self.emap.size_m),
                      self.prefix, self.flights_active, round(time.monotonic() - self._started, 3), self.preset,
                      self.server_id, **place)

    def terrain(self) -> TerrainReply:
        split = TerrainSplit.of(self.emap)
        return TerrainReply.of(self.emap, self.terrain_id, split.train.rects, split.unseen.rects)

    def plan_payload(self, payload: bytes | None, request_id: str | None = None,
                     on_progress: Progress | None = None) -> PlanReply:
        """Parse, validate and answer a JSON plan request; a client's mistake is a :class:`RequestError`."""
        t0 = time.perf_counter()
        try:
            request = PlanRequest.from_json(payload, max_bytes=MAX_REQUEST_BYTES)
        except MessageError as exc:
            self.metrics.record("invalid", False, time.perf_counter() - t0)
            raise RequestError.of(exc) from None
        return self.plan(request, request_id, on_progress)

    def mission_payload(self, payload: bytes | None) -> tuple[bytes, str]:
        """A JSON mission request answered with the file's text and its media type (``models.mission``);
        a path that would leave the band, or a terrain without geo-reference, is a :class:`RequestError`."""
        try:
            request = MissionRequest.from_json(payload, max_bytes=MAX_MISSION_BYTES)
            path = request.path.to_dict()
            text = export_mission(path, self.emap, request.format, request.altitude, self.expert_config)
        except MessageError as exc:
            raise RequestError.of(exc) from None
        except NoeError as exc:
            raise RequestError(str(exc)) from None
        return text.encode(), MEDIA_TYPES[request.format]

    def plan(self, request: PlanRequest, request_id: str | None = None,
             on_progress: Progress | None = None) -> PlanReply:
        """Answer one request, recording its latency; raises :class:`RequestError`.

        The reply's id is the request's own ``request_id`` if it chose one, else ``request_id``
        (the transport's), else a new one; ``on_progress`` gets a policy rollout's progress after
        each plan when the request chose its id."""
        t0 = time.perf_counter()
        ok = False
        try:
            job = self.resolve(request)
            reply = self._plan(job, job.request_id or request_id or uuid.uuid4().hex[:12],
                               on_progress if job.request_id else None)
            ok = True
            return reply
        finally:
            self.metrics.record(request.planner, ok, time.perf_counter() - t0)

    def _plan(self, job: ResolvedPlan, request_id: str, on_progress: Progress | None = None) -> PlanReply:
        if job.planner == "expert":
            return self._expert_reply(job, request_id)
        try:
            future = self._policy_pool.submit(self._policy_reply, job, request_id, on_progress)
            return future.result(timeout=job.timeout_s + ROLLOUT_GRACE_S)
        except cf.TimeoutError:
            future.cancel()
            raise RequestError(f"{job.planner} plan timed out after {job.timeout_s + ROLLOUT_GRACE_S:g} s "
                               "(other plans may be ahead of it)", 504) from None
        except RenderTimeout:  # its budget ran out waiting for a renderer: a timeout like any other
            raise RequestError(f"{job.planner} plan timed out after {job.timeout_s:g} s", 504) from None
        except RenderError as exc:
            raise RequestError(SHUTTING_DOWN if self.closed else f"{job.planner}: {exc}", 503) from None
        except (RuntimeError, cf.CancelledError):
            if self.closed:  # the pool refused the job, or cancelled it, on shutdown
                raise RequestError(SHUTTING_DOWN, 503) from None
            raise

    # -- validation -------------------------------------------------------------------------

    def resolve(self, request: PlanRequest | Any) -> ResolvedPlan:
        """World start and goal of a plan or flight request; bad values are a :class:`RequestError`.

        Two steps of bounds: the schema's per-field bounds (:func:`server.messages.check_bounds`,
        already run on decoded requests, run again here for requests built in Python), then what
        depends on the terrain: points on the map (:meth:`ground_at`), altitudes above the ground
        and under the ceiling (:meth:`altitude`). New request fields get their schema bound in
        ``server/messages.py`` and, if they are places, go through these two methods."""
        try:
            check_bounds(request)
        except MessageError as exc:
            raise RequestError(str(exc)) from None
        if request.planner not in self.planners:
            why = self.missing.get(request.planner, "not configured")
            raise RequestError(f"planner {request.planner!r} is not available: {why}", 503)
        start = self._point("start", request.start)
        goal = self._point("goal", request.goal)
        distance = float(np.hypot(*(goal[:2] - start[:2])))
        if distance < self.expert_config.goal_tolerance_m:
            raise RequestError(f"start and goal are {distance:.2f} m apart: nothing to plan")
        default = self.expert_config.time_budget_s if request.planner == "expert" else POLICY_TIMEOUT_S
        timeout = default if request.timeout_s is None else request.timeout_s
        request_id = getattr(request, "request_id", None)
        if request_id is not None and not REQUEST_ID.fullmatch(request_id):
            raise RequestError(f"request_id must be 1-64 letters, digits, '-' or '_', got {request_id[:70]!r}")
        return ResolvedPlan(request.planner, start, goal, getattr(request.start, "yaw", None), float(timeout),
                            bool(getattr(request, "include_images", False)), int(getattr(request, "seed", 0)),
                            self._observers(getattr(request, "observers", None)),
                            getattr(request, "mode", None) or "rollout", getattr(request, "guard", "map"), request_id)

    def _observers(self, specs: list[Any] | None) -> tuple[Observer, ...]:
        """The request's observers, each on the map with a valid height and range, not too many."""
        try:
            places = [point_xyz(self.emap, f"observers[{i}]", o) for i, o in enumerate(specs or ())]
            return check_observers(self.emap, [Observer(x, y, o.height_m, o.range_m)
                                               for (x, y, _), o in zip(places, specs or (), strict=True)])
        except NoeError as exc:
            raise RequestError(f"observers: {exc}") from None

    @property
    def ceiling_m(self) -> float:
        """Highest altitude a request may name: ``CEILING_LAYERS`` upper layers over the highest point."""
        return float(self.emap.z_max) + CEILING_LAYERS * self.expert_config.max_clearance_m

    def ground_at(self, name: str, x: float, y: float) -> float:
        """Terrain height under ``(x, y)``, which must lie on the map (else a :class:`RequestError`)."""
        sx, sy = self.emap.size_m
        if not self.emap.contains(x, y):
            raise RequestError(f"{name} ({x:g}, {y:g}) is outside the map (0..{sx:g} m east, 0..{sy:g} m north)")
        return float(self.emap.elevation(x, y))

    def altitude(self, name: str, x: float, y: float, z: float | None) -> float:
        """``z`` checked to lie above the ground and under :attr:`ceiling_m`; ``None``: the middle
        of the elevation layers."""
        ground = self.ground_at(name, x, y)
        if z is None:
            return float(self.layers.middle(x, y))
        if z <= ground:
            raise RequestError(f"{name}.z = {z:g} m is under the terrain ({ground:.2f} m at ({x:g}, {y:g}))")
        if z > self.ceiling_m:
            raise RequestError(f"{name}.z = {z:g} m is above the ceiling of {self.ceiling_m:.2f} m (the map's "
                               f"highest point + {CEILING_LAYERS:g} x the {self.expert_config.max_clearance_m:g} m "
                               "upper layer)")
        return float(z)

    def _point(self, name: str, point: StartPose | GoalPoint) -> np.ndarray:
        """Map x, y, z of a point given as ``x, y[, z]`` or, on a geo-referenced terrain, ``lat, lon[, alt_m]``."""
        try:
            x, y, z = point_xyz(self.emap, name, point)
        except NoeError as exc:
            raise RequestError(str(exc)) from None
        return np.array([x, y, self.altitude(name, x, y, z)])

    # -- planners ---------------------------------------------------------------------------

    def _expert_reply(self, job: ResolvedPlan, request_id: str) -> PlanReply:
        x, y, z = map(float, job.start)
        start = Waypoint(x, y, z, yaw=job.start_yaw)
        goal = Waypoint(*map(float, job.goal))
        with self._expert_lock:
            pool = self._expert_pool
            if pool is None:
                raise RequestError(SHUTTING_DOWN, 503)
            wait_s = job.timeout_s + EXPERT_GRACE_S
            deadline = time.monotonic() + wait_s
            future = pool.submit(_run_expert, start, goal, job.timeout_s, job.seed, job.observers)
        finished: list[float] = []  # when the worker answered: this thread may look only later
        future.add_done_callback(lambda _: finished.append(time.monotonic()))
        try:
            path = future.result(timeout=wait_s)
            if finished and finished[0] > deadline:
                raise cf.TimeoutError
        except cf.TimeoutError:
            future.cancel()
            raise RequestError(f"expert timed out after {wait_s:g} s "
                               "(other expert requests may be ahead of it)", 504) from None
        except (cf.process.BrokenProcessPool, cf.CancelledError):
            if self.closed:  # close() ended the workers under this request
                raise RequestError(SHUTTING_DOWN, 503) from None
            self._restart_expert_pool(pool)
            raise RequestError("the expert worker crashed; it has been restarted", 500) from None
        except NoeError as exc:
            raise RequestError(f"expert: {exc}") from None
        return self.reply_for(request_id, path, observers=job.observers)

    def _restart_expert_pool(self, broken: cf.ProcessPoolExecutor) -> None:
        with self._expert_lock:
            if self._expert_pool is broken:
                broken.shutdown(wait=False, cancel_futures=True)
                self._start_expert_pool()

    def policy_plan(self, name: str, start: np.ndarray, goal: np.ndarray, *,
                    timeout_s: float | None = None) -> tuple[PlannedPath, Any, Any, float]:
        """(path, policy plan, images, render ms) from ``start`` facing ``goal``. Safe from any number
        of threads at once; waits at most ``timeout_s`` for a free renderer (:class:`RenderTimeout`)."""
        policy = self.policies[name]
        renderer = _TimedRenderer(self._renderers[policy.config.camera], timeout_s)
        path, plan, images = policy.plan_to_goal(renderer, start, goal)
        return path, plan, images, renderer.elapsed_ms

    def submit_policy_plan(self, name: str, start: np.ndarray, goal: np.ndarray) -> cf.Future:
        """:meth:`policy_plan` on the policy pool (for flights, which must not render on their own thread)."""
        return self._policy_pool.submit(self.policy_plan, name, start, goal)

    def rollout(self, name: str, guard: GuardName, plan_at: PlanAt | None = None, *,
                timeout_s: float | None = None, expert: ExpertConfig | None = None) -> Rollout:
        """The rollout of policy ``name`` with ``guard`` (``models.flight``), planning with ``plan_at``
        (default: :meth:`policy_plan` on the calling thread, each plan waiting at most ``timeout_s``
        for a renderer) and the limits of ``expert`` (default: the server's; a flight in wind makes
        its plans flyable at a wider turn)."""
        policy = self.policies[name]

        def plan_here(position: np.ndarray, goal: np.ndarray) -> tuple[PlannedPath, Any, Any, float]:
            return self.policy_plan(name, position, goal, timeout_s=timeout_s)

        return Rollout(plan_at or plan_here, self.emap, expert or self.expert_config,
                       guard=guard, config=self.rollout_config, layers=self.layers,
                       fov_deg=policy.config.camera.fov_deg, name=name)

    def _policy_reply(self, job: ResolvedPlan, request_id: str, on_progress: Progress | None) -> PlanReply:
        """A policy's answer: its rollout (or single plan) within ``timeout_s``. Past the budget a
        rollout returns what it has flown, infeasible; a first plan not made within it is a 504, as
        any plan not made in time."""
        t0 = time.perf_counter()
        deadline = t0 + job.timeout_s
        report = None if on_progress is None else _progress_reporter(request_id, job, on_progress)
        first_done: list[float] = []

        def on_step(step: RolloutStep) -> None:
            first_done.append(time.perf_counter())
            if report is not None:
                report(step)

        rollout = self.rollout(job.planner, job.guard, timeout_s=job.timeout_s)
        result = rollout.run(job.start, job.goal, single=job.mode == "single", deadline=deadline, on_step=on_step)
        if first_done and first_done[0] > deadline:
            raise RequestError(f"{job.planner} plan timed out after {job.timeout_s:g} s", 504)
        result.path.planning_time_s = time.perf_counter() - t0
        return self.reply_for(request_id, result.path, observers=job.observers, check=result.check,
                              **self.rollout_extras(result, job.mode, job.guard, images=job.include_images))

    def rollout_extras(self, result: RolloutResult, mode: Mode, guard: GuardName, *,
                       images: bool = False) -> dict[str, Any]:
        """A policy reply's fields beyond the path: the first plan's modes, timings, guard, repairs."""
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
            if images:
                extra["images"] = self._images(result.path.planner, first.images, plan)
        return extra

    def _images(self, name: str, images: Any, plan: Any) -> PlanImages:
        config = self.policies[name].config
        far = config.camera.max_depth_m
        predicted = np.asarray(plan.depth_m, dtype=np.float64)
        return PlanImages(encode_png(images.rgb_forward), encode_png(images.rgb_tilted),
                          encode_depth_png(images.depth_m, far), encode_depth_png(predicted, far), far)

    def reply_for(self, request_id: str, path: PlannedPath, observers: tuple[Observer, ...] = (),
                  check: PathVerification | None = None, **extra: Any) -> PlanReply:
        """The wire form of a planner's answer, with its metrics (exposure to ``observers``) on this terrain.

        ``feasible`` is the independent dense check's verdict on the path (inside the map, above the
        terrain, within the vehicle's limits) and the planner's own (the expert's band, a rollout
        reaching its goal); ``reason`` names the planner's failure, or the check's first one and where.
        ``check``: that verification of ``path``, where its planner already made it (a rollout's)."""
        metrics = path.metrics(self.emap, observers)
        doc = path.to_json(self.emap, observers, metrics)
        mean_agl = metrics.mean_agl_m if np.isfinite(metrics.mean_agl_m) else None
        if observers:
            extra["exposure"] = ExposureReply(**doc["exposure"])
        feasible, reason, between = path.feasible and len(path.positions) >= 2, path.reason, None
        if len(path.positions) >= 2:
            check = check or verify_path(path.positions, self.emap, self.expert_config, self.layers)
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
            between_layers=between, **extra)

    def close(self) -> None:
        """Stop the pools: queued work is cancelled and running expert workers and renderer processes
        are terminated, so that shutdown does not wait out an expert's budget (requests in flight get
        a 503)."""
        self.closed = True
        self.close_expert_pool()
        self._policy_pool.shutdown(wait=False, cancel_futures=True)
        for renderer in self._renderers.values():
            renderer.close()
        self._policy_pool.shutdown(wait=True)

    def close_expert_pool(self) -> None:
        with self._expert_lock:
            pool, self._expert_pool = self._expert_pool, None
        if pool is not None:
            workers = list(getattr(pool, "_processes", {}).values())  # no public terminate before 3.14
            pool.shutdown(wait=False, cancel_futures=True)
            for process in workers:
                process.terminate()
            for process in workers:
                process.join(5.0)

    def __enter__(self) -> PlanningService:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _TimedRenderer:
    """Wraps a renderer to measure the time a plan spends waiting for its images (rendering, and
    with a pool also waiting for a free renderer and the transfer)."""

    def __init__(self, renderer: Renderer, timeout_s: float | None) -> None:
        self._renderer = renderer
        self.camera = renderer.camera
        self.emap = renderer.emap
        self.elapsed_ms = 0.0
        self._deadline = None if timeout_s is None else time.monotonic() + timeout_s

    def render(self, position: np.ndarray, quaternion_wxyz: np.ndarray) -> Any:
        t0 = time.perf_counter()
        left = None if self._deadline is None else max(0.0, self._deadline - time.monotonic())
        images = self._renderer.render(position, quaternion_wxyz, timeout_s=left)
        self.elapsed_ms += 1e3 * (time.perf_counter() - t0)
        return images


def wire_repairs(repairs: Repairs) -> PlanRepairs:
    """``models.flight.Repairs`` in the wire form."""
    return PlanRepairs(
        repairs.plans, repairs.plans_changed, repairs.waypoints_lifted, repairs.waypoints_lowered,
        repairs.modes_switched, repairs.waypoints_dropped,
        round(repairs.mean_height_added_m, 4), round(repairs.max_height_added_m, 4),
        round(repairs.max_height_removed_m, 4))


def _progress_reporter(request_id: str, job: ResolvedPlan, on_progress: Progress) -> Callable[[RolloutStep], None]:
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


# -- expert worker process --------------------------------------------------------------------

_EXPERT: Any = None


EXPERT_NICENESS = 10
"""Expert workers run at a lower CPU priority: on 2 cores a policy plan (interactive, ~30 ms) would
otherwise share a core with an expert that is using its whole budget anyway."""


def _init_expert_worker(elevations: np.ndarray, resolution_m: float, config: ExpertConfig) -> None:
    global _EXPERT
    import os

    from models.expert.planner import ExpertPlanner

    os.nice(EXPERT_NICENESS)
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), name="noe-orphan-watch", daemon=True).start()
    _EXPERT = ExpertPlanner(ElevationMap(elevations, resolution_m), config)


ORPHAN_CHECK_S = 1.0
"""How often an expert worker checks that the server that started it is still there."""


def _exit_with_parent(parent: int) -> None:
    """End this worker once its server is gone: a SIGKILLed ``noe serve`` runs no clean-up, and an
    idle pool worker would otherwise wait on its queue forever (found: one left per killed server)."""
    import os

    while os.getppid() == parent:
        time.sleep(ORPHAN_CHECK_S)
    os._exit(0)


def _expert_worker_ready() -> bool:
    return _EXPERT is not None


def _run_expert(start: Waypoint, goal: Waypoint, time_s: float, seed: int,
                observers: tuple[Observer, ...] = ()) -> PlannedPath:
    return _EXPERT.plan(start, goal, time_s=time_s, seed=seed, observers=observers)


def _lod_pixels(emap: ElevationMap, mode: str) -> float:
    from terrains.rendering import LOD_PIXELS

    from .render_detail import sub_pixel_lod_pixels

    if mode not in ("subpixel", "training", "full"):
        raise NoeError(f"render mode must be subpixel, training or full, got {mode!r}")
    return {"subpixel": sub_pixel_lod_pixels, "training": lambda _: LOD_PIXELS, "full": lambda _: 0.0}[mode](emap)
