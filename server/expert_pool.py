"""The expert's process pool: workers that each build an :class:`~models.expert.planner.ExpertPlanner`
once and plan one request at a time, their budgets, and their replacement.

The expert's ``solve()`` holds the GIL for its whole budget (docs/CONVENTIONS.md, "Traps"), so it
runs in worker processes, ``spawn``ed (no fork of a process with zenoh/GL threads) at a lower CPU
priority, each with a pipe of its own, so that the pool knows which process runs which job:

- a request waits in line for an idle worker (first come, first served) and for its answer at
  most its budget plus :data:`EXPERT_GRACE_S`, all told; past that deadline it gets a 504, and a
  worker still running its job is killed (the job cannot be stopped any other way) and replaced;
- a worker that dies under a job (the OOM killer, a crash in OMPL) costs that request nothing:
  the job is retried once, on the next idle worker, with what is left of its budget;
- a keeper thread replaces every worker that ends while idle or fails to start, within
  :data:`WATCH_S` of its end (and the new worker's start-up), so the pool is whole again without
  a request having to find the hole;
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
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any

import numpy as np

from models.config import ExpertConfig
from models.path import PlannedPath, Waypoint
from terrains import ElevationMap, Observer
from terrains.errors import NoeError
from terrains.processes import exit_reason, has_ended

from .errors import SHUTTING_DOWN, RequestError

log = logging.getLogger(__name__)

EXPERT_GRACE_S = 12.0
"""Beyond its budget, how long an expert request may take (waiting in line, layers, sampling the
path): less than the 15 s a ``NoeClient`` waits beyond it, so that a 504 reaches a client still waiting."""
RETRY_RESERVE_S = 5.0
"""Of a request's deadline, what a retry keeps for its own overhead: it plans for at most the time left less this."""
EXPERT_NICENESS = 10
"""Expert workers run at a lower CPU priority: on 2 cores a policy plan (interactive, ~30 ms) would
otherwise share a core with an expert that is using its whole budget anyway."""
START_TIMEOUT_S = 180.0
"""How long a worker may take to start (import OMPL, build its planner; seconds on a loaded machine)."""
WATCH_S = 0.25
"""How often the keeper looks for workers that ended while idle."""
RESTART_BACKOFF_S = (1.0, 5.0, 30.0)
"""Waits after a worker that failed to start, before the next try (the last one repeats)."""
STOP_TIMEOUT_S = 5.0
"""How long stopping a worker waits for its process to be reaped."""


def expert_unavailable() -> str | None:
    """Why the expert cannot run here (its planner does not import), or ``None``: found here, not in a worker."""
    try:
        import models.expert.planner  # noqa: F401
    except ImportError as exc:
        return f"the expert cannot be imported: {exc}"
    return None


@dataclass(eq=False)
class _Worker:
    """The pool's handle on one expert process."""

    process: Any
    """The ``multiprocessing`` process."""
    conn: Connection
    """The pool's end of its pipe."""
    started: float
    """``time.monotonic()`` when it was spawned."""


class ExpertPool:
    """``workers`` expert processes over one terrain; :meth:`plan` from any thread."""

    def __init__(self, emap: ElevationMap, config: ExpertConfig, workers: int = 1) -> None:
        if workers < 1:
            raise NoeError(f"the expert pool needs at least one worker, got {workers}")
        self.emap = emap
        self.config = config
        """The expert's settings for a request that names none."""
        self.workers = workers
        """Expert processes the pool keeps running."""
        self.restarts = 0
        """Workers replaced after they died, hung past a deadline or failed to start."""
        self._ctx = multiprocessing.get_context("spawn")
        self._elevations = np.ascontiguousarray(emap.elevations)
        self._cond = threading.Condition()
        self._starting: list[_Worker] = []
        self._idle: deque[_Worker] = deque()
        self._busy: set[_Worker] = set()
        self._closed = False
        self._failures = 0
        self._keeper = threading.Thread(target=self._keep, name="noe-expert-keeper", daemon=True)
        self._keeper.start()

    @property
    def pids(self) -> list[int]:
        """Process ids of the workers that can take a job now (idle or busy, not still starting)."""
        with self._cond:
            return sorted(w.process.pid for w in (*self._idle, *self._busy))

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

    def _checkout(self, deadline: float, timeout_s: float) -> _Worker:
        """The first idle worker that is alive, waiting in line until ``deadline``."""
        while True:
            with self._cond:
                while not self._idle:
                    if self._closed:
                        raise RequestError(SHUTTING_DOWN, 503)
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise _timed_out(timeout_s)
                    self._cond.wait(left)
                if self._closed:
                    raise RequestError(SHUTTING_DOWN, 503)
                worker = self._idle.popleft()
                self._busy.add(worker)
            if not has_ended(worker.process):
                return worker
            self._stop(worker, "ended while idle")  # before the keeper saw it

    def _run(self, worker: _Worker, job: tuple, deadline: float) -> Any:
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

    def _checkin(self, worker: _Worker) -> None:
        with self._cond:
            self._busy.discard(worker)
            if self._closed:
                return
            self._idle.append(worker)
            self._cond.notify()

    # -- processes --------------------------------------------------------------------------

    def _keep(self) -> None:
        """Keep ``workers`` processes: start the missing ones, take in those that are ready, and
        replace those that end while idle or starting (a busy one is its request's to handle)."""
        next_start = 0.0
        while True:
            with self._cond:
                if self._closed:
                    return
                missing = self.workers - len(self._starting) - len(self._idle) - len(self._busy)
                starting, idle = list(self._starting), list(self._idle)
            if missing > 0 and time.monotonic() >= next_start:
                starting += [self._spawn() for _ in range(missing)]
            try:
                ready = wait([w.conn for w in starting] + [w.process.sentinel for w in starting + idle],
                             timeout=WATCH_S)
            except (OSError, ValueError):  # a pipe closed under the wait: close() stopped its worker
                continue
            for worker in starting + idle:
                if worker.conn in ready or worker.process.sentinel in ready or self._overdue(worker):
                    if not self._take_in(worker):
                        self._failures += 1
                        next_start = time.monotonic() + RESTART_BACKOFF_S[min(self._failures,
                                                                              len(RESTART_BACKOFF_S)) - 1]

    def _spawn(self) -> _Worker:
        parent, child = self._ctx.Pipe(duplex=True)
        process = self._ctx.Process(target=_serve, name="noe-expert", daemon=True,
                                    args=(child, self._elevations, self.emap.resolution_m, self.config))
        process.start()
        child.close()
        worker = _Worker(process, parent, time.monotonic())
        with self._cond:
            self._starting.append(worker)
        return worker

    def _overdue(self, worker: _Worker) -> bool:
        with self._cond:
            return worker in self._starting and time.monotonic() - worker.started > START_TIMEOUT_S

    def _take_in(self, worker: _Worker) -> bool:
        """Act on a worker the keeper watches: one that says it is ready goes idle, one that ended
        (or sent something else) is stopped. False for a worker that failed to start."""
        with self._cond:
            starting = worker in self._starting
            if not starting and worker not in self._idle:
                return True  # taken by a request meanwhile: its business now
        if starting:
            message: Any = None
            if worker.conn.poll():
                try:
                    message = worker.conn.recv()
                except (OSError, EOFError):
                    pass
            if message == ("ready",):
                with self._cond:
                    self._starting.remove(worker)
                    if not self._closed:
                        self._idle.append(worker)
                        self._cond.notify()
                self._failures = 0
                return True
            failed = isinstance(message, tuple) and message[0] == "failed"
            self._stop(worker, f"could not start: {message[1]}" if failed else "could not start", level=logging.ERROR)
            return False
        if not has_ended(worker.process):
            return True  # an idle worker's pipe is readable only when it ends
        self._stop(worker, "ended while idle")
        return True

    def _stop(self, worker: _Worker, what: str, level: int = logging.WARNING) -> None:
        """End ``worker``'s process and forget it (the keeper starts its successor). Once per
        worker: a second close of its pipe would close whatever file has taken the descriptor since."""
        with self._cond:
            known = worker in self._busy or worker in self._idle or worker in self._starting
            self._busy.discard(worker)
            if worker in self._idle:
                self._idle.remove(worker)
            if worker in self._starting:
                self._starting.remove(worker)
            closed = self._closed
            if known and not closed:
                self.restarts += 1
        if not known:
            return
        if worker.process.is_alive():
            worker.process.kill()
        worker.process.join(STOP_TIMEOUT_S)
        worker.conn.close()
        if not closed:
            log.log(level, "expert worker %s %s (%s); starting another", worker.process.pid, what,
                    exit_reason(worker.process))

    def close(self) -> None:
        """End the workers at once, running jobs included (their requests get a 503)."""
        with self._cond:
            self._closed = True
            workers = [*self._starting, *self._idle, *self._busy]
            self._cond.notify_all()
        for worker in workers:
            self._stop(worker, "stopped")
        self._keeper.join(STOP_TIMEOUT_S)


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
    conn.send(("ready",))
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
