"""The expert's process pool: workers that each build an :class:`~models.expert.planner.ExpertPlanner`
once and plan one request at a time, their budgets, and their restart.

The expert's ``solve()`` holds the GIL for its whole budget (docs/CONVENTIONS.md, "Traps"), so it
runs in worker processes, ``spawn``ed (no fork of a process with zenoh/GL threads) and at a lower
CPU priority. A request waits at most its budget plus :data:`EXPERT_GRACE_S`; if the pool is busy
longer, it gets a timeout error and its job is cancelled if it has not started.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import threading
import time
from typing import Any

import numpy as np

from models.config import ExpertConfig
from models.path import PlannedPath, Waypoint
from terrains import ElevationMap, Observer
from terrains.errors import NoeError

from .errors import SHUTTING_DOWN, RequestError

EXPERT_GRACE_S = 15.0
"""Beyond its budget, how long an expert request may take (worker start, layers, sampling the path)."""
EXPERT_NICENESS = 10
"""Expert workers run at a lower CPU priority: on 2 cores a policy plan (interactive, ~30 ms) would
otherwise share a core with an expert that is using its whole budget anyway."""
ORPHAN_CHECK_S = 1.0
"""How often an expert worker checks that the server that started it is still there."""


def expert_unavailable() -> str | None:
    """Why the expert cannot run here (its planner does not import), or ``None``: found here, not in a worker."""
    try:
        import models.expert.planner  # noqa: F401
    except ImportError as exc:
        return f"the expert cannot be imported: {exc}"
    return None


class ExpertPool:
    """``workers`` expert processes over one terrain; :meth:`plan` from any thread."""

    def __init__(self, emap: ElevationMap, config: ExpertConfig, workers: int = 1) -> None:
        self.emap = emap
        self.config = config
        self.workers = workers
        """Expert processes the pool keeps running."""
        self._elevations = np.asarray(emap.elevations)
        self._lock = threading.Lock()
        self._closed = False
        self._executor: cf.ProcessPoolExecutor | None = self._start()

    def _start(self) -> cf.ProcessPoolExecutor:
        ctx = multiprocessing.get_context("spawn")
        executor = cf.ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=_init_worker,
                                          initargs=(self._elevations, self.emap.resolution_m, self.config))
        executor.submit(_worker_ready)  # start the workers now, not on the first request
        return executor

    def plan(self, start: Waypoint, goal: Waypoint, *, timeout_s: float, seed: int,
             observers: tuple[Observer, ...] = ()) -> PlannedPath:
        """The expert's path within ``timeout_s`` (plus :data:`EXPERT_GRACE_S`); every failure is a
        :class:`RequestError`: 504 timed out, 500 the worker crashed (the pool is restarted), 503
        shutting down, 400 the planner refused the request."""
        with self._lock:
            executor = self._executor
            if executor is None:
                raise RequestError(SHUTTING_DOWN, 503)
            wait_s = timeout_s + EXPERT_GRACE_S
            deadline = time.monotonic() + wait_s
            future = executor.submit(_run_expert, start, goal, timeout_s, seed, observers)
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
            if self._closed:  # close() ended the workers under this request
                raise RequestError(SHUTTING_DOWN, 503) from None
            self._restart(executor)
            raise RequestError("the expert worker crashed; it has been restarted", 500) from None
        except NoeError as exc:
            raise RequestError(f"expert: {exc}") from None
        return path

    def _restart(self, broken: cf.ProcessPoolExecutor) -> None:
        with self._lock:
            if self._executor is broken:
                broken.shutdown(wait=False, cancel_futures=True)
                self._executor = self._start()

    def close(self) -> None:
        """End the workers at once, running jobs included (their requests get a 503)."""
        with self._lock:
            self._closed = True
            executor, self._executor = self._executor, None
        if executor is not None:
            workers = list(getattr(executor, "_processes", {}).values())  # no public terminate before 3.14
            executor.shutdown(wait=False, cancel_futures=True)
            for process in workers:
                process.terminate()
            for process in workers:
                process.join(5.0)


# -- the worker process -----------------------------------------------------------------------

_EXPERT: Any = None


def _init_worker(elevations: np.ndarray, resolution_m: float, config: ExpertConfig) -> None:
    global _EXPERT
    import os

    from models.expert.planner import ExpertPlanner

    os.nice(EXPERT_NICENESS)
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), name="noe-orphan-watch", daemon=True).start()
    _EXPERT = ExpertPlanner(ElevationMap(elevations, resolution_m), config)


def _exit_with_parent(parent: int) -> None:
    """End this worker once its server is gone: a SIGKILLed ``noe serve`` runs no clean-up, and an
    idle pool worker would otherwise wait on its queue forever."""
    import os

    while os.getppid() == parent:
        time.sleep(ORPHAN_CHECK_S)
    os._exit(0)


def _worker_ready() -> bool:
    return _EXPERT is not None


def _run_expert(start: Waypoint, goal: Waypoint, time_s: float, seed: int,
                observers: tuple[Observer, ...] = ()) -> PlannedPath:
    return _EXPERT.plan(start, goal, time_s=time_s, seed=seed, observers=observers)
