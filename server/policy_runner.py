"""The policies: loaded checkpoints, their cameras' renderers, and the rollout that answers a request.

Policy plans (render two cameras, one forward pass) run on their own thread pool, so they never
queue behind an expert. Their cameras are rendered by a :class:`terrains.render_pool.RenderPool`
per camera configuration: ``render_workers`` renderer processes (default one per core), each with
its own GL context, lent to the policy threads in turn, so that renders run in parallel while
inference runs on the policy threads (onnxruntime and torch release the GIL). With
``render_workers=0`` the policy threads render in this process, one at a time (a
:class:`terrains.render_pool.SerialRenderer`: llvmpipe segfaults with two threads rendering); the
serving benchmark compares the two.

Software rendering dominates a policy plan (about 13 ms for the two cameras against 2-6 ms of
inference). The server renders with the same :class:`~terrains.rendering.TerrainRenderer` as
``noe collect`` (same scene, texture, culling), with its level of detail set by
:mod:`server.render_detail`. Policies run on onnxruntime by default: a checkpoint is served from
its ONNX export (:mod:`models.policy.onnx_cache`), so the server needs no torch; ``"torch"`` runs
the checkpoint on torch, for comparison.
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from models.config import METHODS, ExpertConfig
from models.flight import PlanAt, Rollout, RolloutConfig, RolloutResult, RolloutStep, calibration_beside
from models.path import PlannedPath
from models.policy.inference import PolicyBackend, PolicyPlanner
from terrains import ElevationLayers, ElevationMap
from terrains.errors import NoeError
from terrains.render_pool import Renderer, RenderError, RenderLost, RenderTimeout, make_renderer

from .errors import SHUTTING_DOWN, RequestError
from .lanes import Lane
from .messages import GuardName
from .resolve import ResolvedPlan

log = logging.getLogger(__name__)

POLICY_WAITING = 32
"""Policy plan requests that may wait for a policy thread; one more is answered busy at once: a plan
takes tens of milliseconds, so a longer line only means answers nobody waits for. Flights' plans
are not counted: each vehicle waits for one at a time, and vehicles are bounded (``server.flight``)."""
PLANS_PER_CLIENT_SHARE = 4
"""By default one client may run a quarter of the policy threads' plans at once (at least one): with
two threads per renderer, half the renderers, so that the other clients always have the rest."""
ROLLOUT_GRACE_S = 5.0
"""Beyond its budget, how long a policy answer may take: the rollout stops itself at the budget and
returns what it has, so this only bounds a queue of other plans ahead of it."""

PolicyPlanResult = tuple[PlannedPath, Any, Any, float]
"""(path, policy plan, images, render ms) of one policy plan."""


def load_policies(paths: Mapping[str, str | Path], backend: PolicyBackend) -> tuple[dict[str, PolicyPlanner],
                                                                                      dict[str, str]]:
    """The checkpoints that load as the method they are named for, and why each other one did not."""
    policies: dict[str, PolicyPlanner] = {}
    missing: dict[str, str] = {}
    for name, raw in paths.items():
        path = Path(raw)
        if not path.exists():
            missing[name] = f"no checkpoint at {path}"
            continue
        try:
            policy = PolicyPlanner.load(path, backend=backend)
        except NoeError as exc:
            missing[name] = f"checkpoint {path} refused: {exc}"
            continue
        if policy.method != name:
            missing[name] = f"checkpoint {path} was trained as {policy.method!r}, not {name!r}"
            continue
        policies[name] = policy
    return policies, missing


def folder_checkpoints(folder: Path) -> dict[str, Path]:
    """The policies a folder holds, as ``models/checkpoints`` does: ``NAME.pt`` (served from the ONNX
    export beside it, ``models.policy.onnx_cache``), else ``NAME.onnx``, for each method."""
    found: dict[str, Path] = {}
    for name in METHODS:
        files = [folder / f"{name}{suffix}" for suffix in (".pt", ".onnx") if (folder / f"{name}{suffix}").is_file()]
        if files:
            found[name] = files[0]
    return found


def load_folder(folder: str | Path, backend: PolicyBackend) -> dict[str, PolicyPlanner]:
    """The policies of a folder (``noe serve --policies``); one that is missing, holds none, holds one
    that does not load as the method it is named for, or a broken onboard calibration
    (``onboard_calibration.json``, the pair's own) is a :class:`NoeError`: asked for by name, it stops
    the server at start rather than serving without it."""
    path = Path(folder)
    if not path.is_dir():
        raise NoeError(f"policies folder {path}: no such folder")
    files = folder_checkpoints(path)
    if not files:
        names = ", ".join(f"{name}{suffix}" for name in METHODS for suffix in (".pt", ".onnx"))
        raise NoeError(f"policies folder {path} holds none of {names}")
    policies, missing = load_policies(files, backend)
    if missing:
        raise NoeError(f"policies folder {path}: {next(iter(missing.values()))}")
    try:
        calibration_beside(next(iter(files.values())))
    except NoeError as exc:
        raise NoeError(f"policies folder {path}: {exc}") from None
    return policies


def vehicle_folders(root: Path) -> list[Path]:
    """The subfolders of ``root`` that hold policies, by name: ``models/checkpoints/<vehicle>/``, the
    policies shipped for a vehicle beside the paper's."""
    if not root.is_dir():
        return []
    return [folder for folder in sorted(root.iterdir()) if folder.is_dir() and folder_checkpoints(folder)]


class PolicyRunner:
    """Loaded policies, one renderer (pool) per camera configuration, and the policy threads."""

    def __init__(self, emap: ElevationMap, policies: dict[str, PolicyPlanner], expert_config: ExpertConfig,
                 layers: ElevationLayers, *, lod_pixels: float, render_workers: int, render_threads: int | None,
                 policy_workers: int | None, plans_per_client: int | None = None) -> None:
        """``render_workers``: renderer processes per camera (0: render in this process, one at a
        time); ``render_threads``: llvmpipe's threads in each (``terrains.render_pool.RenderPool``);
        ``policy_workers``: policy threads (``None``: two per renderer process, at least 2, so that
        every renderer has the next job waiting); ``plans_per_client``: plan requests of one client
        (:mod:`server.clients`) running at once, the rest waiting in line (``None``: a quarter of the
        policy threads, at least 1)."""
        self.emap = emap
        self.policies = policies
        self.calibrations = {name: calibration_beside(p.loaded_from) for name, p in policies.items()}
        """Each policy's onboard-guard calibration: its pair's own, else the shipped one."""
        self.expert_config = expert_config
        self.layers = layers
        self.lod_pixels = lod_pixels
        """The renderers' level of detail (see :mod:`server.render_detail`)."""
        self.render_workers = render_workers
        """Renderer processes per camera (0: policies render in this process, one at a time)."""
        self.render_threads = render_threads
        self.rollout_config = RolloutConfig()
        """How policy rollouts fly their plans (``models.flight.RolloutConfig``)."""
        self.renderers = self._start_renderers()
        """One renderer (pool) per camera configuration of the loaded policies."""
        self.policy_workers = policy_workers or max(2, 2 * render_workers)
        self.plans_per_client = plans_per_client or max(1, self.policy_workers // PLANS_PER_CLIENT_SHARE)
        """Plan requests (a rollout is one) of one client that run at once; a flight's plans are not capped."""
        self._lane = Lane("policy plans", self.policy_workers, POLICY_WAITING, per_client=self.plans_per_client)
        self._closed = False

    def _start_renderers(self) -> dict[Any, Renderer]:
        renderers: dict[Any, Renderer] = {}
        try:
            for policy in self.policies.values():
                camera = policy.config.camera
                if camera not in renderers:
                    renderers[camera] = make_renderer(self.emap, camera, lod_pixels=self.lod_pixels,
                                                      workers=self.render_workers, render_threads=self.render_threads)
        except BaseException:
            for renderer in renderers.values():
                renderer.close()
            raise
        return renderers

    def warm_up(self) -> None:
        """Build every policy thread's renderers and run each policy once, so that the first request
        does not pay for GL set-up and torch's first call (seconds, against milliseconds a plan)."""
        if not self.policies:
            return
        barrier = threading.Barrier(self.policy_workers)
        size_x, size_y = self.emap.size_m
        start, goal = np.array([0.25 * size_x, 0.5 * size_y]), np.array([0.75 * size_x, 0.5 * size_y])
        start3 = np.append(start, self.layers.middle(*start))
        goal3 = np.append(goal, self.layers.middle(*goal))

        def warm() -> None:
            for name in self.policies:
                self.policy_plan(name, start3, goal3)
            barrier.wait(timeout=120)  # hold this thread so that the next job starts another

        for future in [self._submit(warm) for _ in range(self.policy_workers)]:
            future.result()

    def policy_plan(self, name: str, start: np.ndarray, goal: np.ndarray, *,
                    timeout_s: float | None = None) -> PolicyPlanResult:
        """(path, policy plan, images, render ms) from ``start`` facing ``goal``. Safe from any number
        of threads at once; waits at most ``timeout_s`` for a free renderer (:class:`RenderTimeout`)."""
        policy = self.policies[name]
        renderer = _TimedRenderer(self.renderers[policy.config.camera], timeout_s)
        path, plan, images = policy.plan_to_goal(renderer, start, goal)
        return path, plan, images, renderer.elapsed_ms

    def running_plans(self, client: str) -> int:
        """How many of ``client``'s plan requests run on the policy threads now (at most :attr:`plans_per_client`)."""
        return self._lane.running(client)

    def waiting_plans(self, client: str) -> int:
        """How many of ``client``'s plan requests wait in line for their turn."""
        return self._lane.waiting(client)

    def submit_policy_plan(self, name: str, start: np.ndarray, goal: np.ndarray) -> cf.Future:
        """:meth:`policy_plan` on the policy threads (for flights, which must not render on their own
        thread), in line however long it is."""
        return self._lane.submit_uncounted(self.policy_plan, name, start, goal)

    def _submit(self, fn: Callable[..., Any], *args: Any) -> cf.Future:
        future = self._lane.submit(fn, *args)
        if future is None:
            raise self._lane.busy()
        return future

    def rollout(self, name: str, guard: GuardName, plan_at: PlanAt | None = None, *,
                timeout_s: float | None = None, expert: ExpertConfig | None = None) -> Rollout:
        """The rollout of policy ``name`` with ``guard`` (``models.flight``), planning with ``plan_at``
        (default: :meth:`policy_plan` on the calling thread, each plan waiting at most ``timeout_s``
        for a renderer) and the limits of ``expert`` (default: the server's; a flight in wind makes
        its plans flyable at a wider turn)."""
        policy = self.policies[name]

        def plan_here(position: np.ndarray, goal: np.ndarray) -> PolicyPlanResult:
            return self.policy_plan(name, position, goal, timeout_s=timeout_s)

        return Rollout(plan_at or plan_here, self.emap, expert or self.expert_config,
                       guard=guard, config=self.rollout_config, layers=self.layers,
                       fov_deg=policy.config.camera.fov_deg, name=name,
                       calibration=self.calibrations[name])

    def answer(self, job: ResolvedPlan, on_step: Callable[[RolloutStep], None] | None = None) -> RolloutResult:
        """The rollout (or single plan) that answers ``job``, on the policy pool, within its
        ``timeout_s``; every failure is a :class:`RequestError` (504 timed out, 503 a renderer lost
        or shutting down, or the policy threads' line is full)."""
        try:
            future = self._submit(self._rollout_within_budget, job, on_step)
            return future.result(timeout=job.timeout_s + ROLLOUT_GRACE_S)
        except cf.TimeoutError:
            future.cancel()
            raise RequestError(f"{job.planner} plan timed out after {job.timeout_s + ROLLOUT_GRACE_S:g} s "
                               "(other plans may be ahead of it)", 504) from None
        except RenderTimeout:  # its budget ran out waiting for a renderer: a timeout like any other
            raise RequestError(f"{job.planner} plan timed out after {job.timeout_s:g} s", 504) from None
        except RenderError as exc:
            raise RequestError(SHUTTING_DOWN if self._closed else f"{job.planner}: {exc}", 503) from None
        except (RuntimeError, cf.CancelledError):
            if self._closed:  # the pool refused the job, or cancelled it, on shutdown
                raise RequestError(SHUTTING_DOWN, 503) from None
            raise

    def _rollout_within_budget(self, job: ResolvedPlan,
                               on_step: Callable[[RolloutStep], None] | None) -> RolloutResult:
        """Past the budget a rollout returns what it has flown, infeasible; a first plan not made
        within it is a 504, as any plan not made in time."""
        t0 = time.perf_counter()
        deadline = t0 + job.timeout_s
        first_done: list[float] = []

        def step_done(step: RolloutStep) -> None:
            first_done.append(time.perf_counter())
            if on_step is not None:
                on_step(step)

        rollout = self.rollout(job.planner, job.guard, timeout_s=job.timeout_s)
        result = rollout.run(job.start, job.goal, single=job.mode == "single", deadline=deadline, on_step=step_done)
        if first_done and first_done[0] > deadline:
            raise RequestError(f"{job.planner} plan timed out after {job.timeout_s:g} s", 504)
        result.path.planning_time_s = time.perf_counter() - t0
        return result

    def close(self) -> None:
        """Cancel queued plans and stop the renderers (plans in flight get a 503)."""
        self._closed = True
        self._lane.shutdown(wait=False, cancel_futures=True)
        for renderer in self.renderers.values():
            renderer.close()
        self._lane.shutdown(wait=True)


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
        """The images; a render whose renderer process died is sent once more, to the next free one."""
        t0 = time.perf_counter()
        try:
            images = self._renderer.render(position, quaternion_wxyz, timeout_s=self._left())
        except RenderLost as exc:
            log.warning("%s; rendering the pose again", exc)
            images = self._renderer.render(position, quaternion_wxyz, timeout_s=self._left())
        self.elapsed_ms += 1e3 * (time.perf_counter() - t0)
        return images

    def _left(self) -> float | None:
        return None if self._deadline is None else max(0.0, self._deadline - time.monotonic())
