"""The expert's process pool: workers that each build an :class:`~models.expert.planner.ExpertPlanner`
once and plan one request at a time, their budgets, and their replacement.

The expert's ``solve()`` holds the GIL for its whole budget (docs/CONVENTIONS.md, "Traps"), so it
runs in worker processes, ``spawn``ed (no fork of a process with zenoh/GL threads) at a lower CPU
priority, each with a pipe of its own, so that the pool knows which process runs which job:

- a request waits in line for an idle worker (first come, first served) and for its answer at
  most its budget plus :data:`EXPERT_GRACE_S`, all told; past that deadline it gets a 504, and a
  worker still running its job is killed (the job cannot be stopped any other way) and replaced;
- long jobs (budgets over :data:`LONG_JOB_S`) hold at most ``workers`` processes; a shorter
  request that finds them all held gets one more worker (the spare, at once), retired when the
  long jobs no longer hold them all;
- a worker that dies under a job (the OOM killer, a crash in OMPL) costs that request nothing:
  the job is retried once, on the next idle worker, with what is left of its budget;
- a worker taken out of service (dead, hung, or found dead while idle by the keeper within
  :data:`~terrains.processes.WATCH_S`) is replaced by a spare started and ready beforehand, so the
  pool is whole again at once, and the keeper (:class:`terrains.processes.Keeper`) starts the next
  spare in the background;
- a worker exits when its pipe closes, so a server killed with SIGKILL leaves none behind once
  they finish the job in hand.
"""

from __future__ import annotations

import logging
import multiprocessing
import signal
import threading
import time
from collections import deque
from multiprocessing.connection import Connection, wait
from typing import Any

import numpy as np

from models.config import ExpertConfig
from models.path import PlannedPath, Waypoint
from terrains import ElevationMap, Observer
from terrains.errors import NoeError
from terrains.processes import READY, Keeper, Worker, end, exit_reason, has_ended, spawn

from .errors import SHUTTING_DOWN, RequestError

log = logging.getLogger(__name__)

EXPERT_GRACE_S = 12.0
"""Beyond its budget, how long an expert request may take (waiting in line, layers, sampling the
path): less than the 15 s a ``NoeClient`` waits beyond it, so that a 504 reaches a client still waiting."""
RETRY_RESERVE_S = 5.0
"""Of a request's deadline, what a retry keeps for its own overhead: it plans for at most the time left less this."""
LONG_JOB_S = 60.0
"""An expert request with a budget over this is long. Long jobs hold at most ``workers`` processes,
and while they hold them all a shorter request gets one process more (the spare, at once), retired
when they no longer do: a 600 s job holds up nobody's 2 s plan."""
EXPERT_NICENESS = 10
"""Expert workers run at a lower CPU priority: on 2 cores a policy plan (interactive, ~30 ms) would
otherwise share a core with an expert that is using its whole budget anyway."""


def expert_unavailable() -> str | None:
    """Why the expert cannot run here (its planner does not import), or ``None``: found here, not in a worker."""
    try:
        import models.expert.planner  # noqa: F401
    except ImportError as exc:
        return f"the expert cannot be imported: {exc}"
    return None


class ExpertPool:
    """``workers`` expert processes over one terrain, and ``spares`` ready to replace one; :meth:`plan` from any thread."""

    def __init__(self, emap: ElevationMap, config: ExpertConfig, workers: int = 1, spares: int = 1) -> None:
        if workers < 1:
            raise NoeError(f"the expert pool needs at least one worker, got {workers}")
        if spares < 0:
            raise NoeError(f"the expert pool's spares must be 0 or more, got {spares}")
        self.emap = emap
        self.config = config
        """The expert's settings for a request that names none."""
        self.workers = workers
        """Expert processes the pool keeps running."""
        self.spares = spares
        """Processes kept started and ready beside them, to replace one at once."""
        self.restarts = 0
        """Workers replaced after they died or hung past a deadline."""
        self._ctx = multiprocessing.get_context("spawn")
        self._elevations = np.ascontiguousarray(emap.elevations)
        self._cond = threading.Condition()
        self._idle: deque[Worker] = deque()
        self._busy: set[Worker] = set()
        self._long: set[Worker] = set()
        """The busy workers running a long job (a budget over :data:`LONG_JOB_S`)."""
        self._extra = 0
        """Workers in service beyond ``workers``, for short jobs while long ones hold the rest."""
        self._closed = False
        self._keeper = Keeper("expert worker", self._spawn, spares=spares, deliver=self._deliver,
                              idle=self._idle_now, ended=lambda worker: self._stop(worker, "ended while idle"))
        self._keeper.order(workers)

    @property
    def pids(self) -> list[int]:
        """Process ids of the workers that can take a job now (idle or busy, not the spares)."""
        with self._cond:
            return sorted(w.process.pid for w in (*self._idle, *self._busy))

    @property
    def spare_pids(self) -> list[int]:
        """Process ids of the ready spares."""
        return self._keeper.spare_pids

    @property
    def busy(self) -> int:
        """Workers running a job now."""
        with self._cond:
            return len(self._busy)

    # -- requests ---------------------------------------------------------------------------

    def plan(self, start: Waypoint, goal: Waypoint, *, timeout_s: float, seed: int,
             observers: tuple[Observer, ...] = (), config: ExpertConfig | None = None) -> PlannedPath:
        """The expert's path within ``timeout_s`` (plus :data:`EXPERT_GRACE_S`), planned with
        ``config`` (default: the pool's). Every failure is a :class:`RequestError`: 504 timed out,
        503 shutting down, 400 the planner refused the request, 500 the workers died under it twice."""
        deadline = time.monotonic() + timeout_s + EXPERT_GRACE_S
        config, budget = config or self.config, timeout_s
        for _ in range(2):
            worker = self._checkout(deadline, timeout_s)
            reply = self._run(worker, (config, start, goal, budget, seed, observers), deadline)
            if reply is _HUNG:
                self._stop(worker, f"still ran its job at the deadline of {timeout_s + EXPERT_GRACE_S:g} s")
                raise _timed_out(timeout_s)
            if reply is not _LOST:
                self._checkin(worker)
                return _answer(reply)
            self._stop(worker, "died under a job")
            if self._closed:
                raise RequestError(SHUTTING_DOWN, 503)
            budget = min(timeout_s, deadline - time.monotonic() - RETRY_RESERVE_S)  # the retry plans for what is left
            if budget <= 0:
                raise RequestError("the expert worker died under this request, with no time left to retry it; "
                                   "it has been replaced", 500)
        raise RequestError("the expert worker died under this request and under its retry; both have been replaced",
                           500)

    def _checkout(self, deadline: float, timeout_s: float) -> Worker:
        """The first idle worker that is alive and may take a job of ``timeout_s``, waiting in line
        until ``deadline``; a short job behind long ones orders one more worker instead."""
        long = timeout_s > LONG_JOB_S
        while True:
            worker = self._take(long, deadline, timeout_s)
            if worker is None:
                self._keeper.order()  # the spare, at once: the short job takes it below
            elif not has_ended(worker.process):
                return worker
            else:
                self._stop(worker, "ended while idle")  # before the keeper saw it

    def _take(self, long: bool, deadline: float, timeout_s: float) -> Worker | None:
        """An idle worker once one may take the job; ``None`` where a short job should have one more."""
        with self._cond:
            while not (self._idle and (not long or len(self._long) < self.workers)):
                if self._closed:
                    raise RequestError(SHUTTING_DOWN, 503)
                if not long and not self._extra and len(self._long) >= self.workers:
                    self._extra += 1
                    return None
                left = deadline - time.monotonic()
                if left <= 0:
                    raise _timed_out(timeout_s)
                self._cond.wait(left)
            if self._closed:
                raise RequestError(SHUTTING_DOWN, 503)
            if deadline <= time.monotonic():  # a worker came too late: the job would only end it
                raise _timed_out(timeout_s)
            worker = self._idle.popleft()
            self._busy.add(worker)
            if long:
                self._long.add(worker)
            return worker

    def _run(self, worker: Worker, job: tuple, deadline: float) -> Any:
        """The worker's reply to ``job``; :data:`_LOST` if it died first, :data:`_HUNG` at the deadline."""
        try:
            worker.conn.send(job)
        except (OSError, ValueError):
            return _LOST
        ready = wait([worker.conn, worker.process.sentinel], timeout=max(0.0, deadline - time.monotonic()))
        if not ready:
            return _HUNG
        if worker.conn in ready:
            try:
                return worker.conn.recv()
            except (OSError, EOFError):
                pass
        return _LOST

    def _checkin(self, worker: Worker) -> None:
        """Back to the idle ones, or retired if it is one more than the long jobs now need."""
        with self._cond:
            self._busy.discard(worker)
            self._long.discard(worker)
            if self._closed:
                return
            surplus = self._extra > 0 and len(self._long) < self.workers
            if surplus:
                self._extra -= 1
            else:
                self._idle.append(worker)
            self._cond.notify_all()  # a long job may take an idle worker now, whichever went
        if surplus:
            end(worker)

    # -- processes --------------------------------------------------------------------------

    def _spawn(self) -> Worker:
        return spawn(self._ctx, "noe-expert", _serve, (self._elevations, self.emap.resolution_m, self.config))

    def _deliver(self, worker: Worker) -> bool:
        with self._cond:
            if self._closed:
                return False
            self._idle.append(worker)
            self._cond.notify_all()
        return True

    def _idle_now(self) -> list[Worker]:
        with self._cond:
            return list(self._idle)

    def _stop(self, worker: Worker, what: str) -> None:
        """Take ``worker`` out of service, order its successor (a spare at once), then end its
        process. Once per worker: the request it failed and the keeper may both see it end."""
        with self._cond:
            known = worker in self._busy or worker in self._idle
            self._busy.discard(worker)
            self._long.discard(worker)
            if worker in self._idle:
                self._idle.remove(worker)
            closed = self._closed
            if known and not closed:
                self.restarts += 1
            replace = known and not closed and not self._extra
            if known and not closed and self._extra:
                self._extra -= 1  # one more than needed was in service: it goes without a successor
        if not known:
            return
        if replace:
            self._keeper.order()
        end(worker)
        if not closed:
            log.warning("expert worker %s %s (%s); its successor takes over", worker.process.pid, what,
                        exit_reason(worker.process))

    def close(self) -> None:
        """End the workers at once, running jobs included (their requests get a 503), and the spares."""
        with self._cond:
            self._closed = True
            workers = [*self._idle, *self._busy]
            self._cond.notify_all()
        self._keeper.close()
        for worker in workers:
            self._stop(worker, "stopped")


_LOST = ("lost",)
"""The reply of a worker that ended before answering."""
_HUNG = ("hung",)
"""The reply of a worker still running its job at the request's deadline."""


def _timed_out(timeout_s: float) -> RequestError:
    return RequestError(f"expert timed out after {timeout_s + EXPERT_GRACE_S:g} s "
                        "(other expert requests may be ahead of it)", 504)


def _answer(reply: tuple) -> PlannedPath:
    """The path in a worker's reply, or the error it stands for."""
    kind, payload = reply
    if kind == "path":
        return payload
    if kind == "refused":
        raise RequestError(f"expert: {payload}")
    raise RuntimeError(f"expert worker: {payload}")  # a bug: not the client's, the worker lives on




# -- the worker process -----------------------------------------------------------------------

def _serve(conn: Connection, elevations: np.ndarray, resolution_m: float, config: ExpertConfig) -> None:
    """An expert process: build the planner, then plan jobs until told to stop or orphaned."""
    import os

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group; the server decides
    emap = ElevationMap(elevations, resolution_m)
    try:
        from models.expert.planner import ExpertPlanner

        planner = ExpertPlanner(emap, config)
    except Exception as exc:  # noqa: BLE001 (reported to the pool, which logs it)
        conn.send(("failed", f"{type(exc).__name__}: {exc}"))
        return
    os.nice(EXPERT_NICENESS)  # only now: a replacement starting at low priority would wait out the load
    try:
        conn.send(READY)
    except OSError:
        return  # its parent died while it started
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return  # the server is gone
        if job is None:
            return
        job_config, start, goal, time_s, seed, observers = job
        if job_config != planner.config:  # a request for another vehicle
            planner = ExpertPlanner(emap, job_config)
        try:
            reply: tuple = ("path", planner.plan(start, goal, time_s=time_s, seed=seed, observers=observers))
        except NoeError as exc:
            reply = ("refused", str(exc))
        except Exception as exc:  # noqa: BLE001 (the request fails, the worker lives on)
            reply = ("failed", f"{type(exc).__name__}: {exc}")
        try:
            conn.send(reply)
        except (OSError, EOFError):
            return
