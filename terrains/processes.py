"""Worker processes seen from their parent: starting them, knowing when one has ended and why, and
a :class:`Keeper` that has a ready successor on hand for every pool of them.

The render pool (:mod:`terrains.render_pool`) and the server's expert pool both keep their own
``spawn``ed processes, each with a pipe of its own, so that one dead or hung worker can be replaced
without breaking the rest. A process tells its parent it is ready with :data:`READY` (or
``("failed", why)``) once it has built what it needs, and then waits on its pipe.

Starting one is slow (an interpreter, the imports, a MuJoCo scene or an OMPL planner: 2-20 s on a
loaded machine), so a pool's keeper keeps ``spares`` processes started and ready beside the pool:
a pool that loses one takes a spare at once, whole again in milliseconds, and the keeper starts the
next spare in the background. A spare waits on its pipe and costs memory, no CPU.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any

log = logging.getLogger(__name__)

READY = "ready"
"""What a worker process sends once it can take jobs."""
START_TIMEOUT_S = 180.0
"""How long a worker may take to start (imports, then its scene or planner; seconds on a loaded machine)."""
STOP_TIMEOUT_S = 5.0
"""How long stopping a worker waits for its process to be reaped."""
RESTART_BACKOFF_S = (1.0, 5.0, 30.0)
"""Waits after a worker that failed to start, before the next try (the last one repeats)."""
WATCH_S = 0.25
"""How often a keeper looks for processes that ended while idle."""


@dataclass(eq=False)
class Worker:
    """A parent's handle on one worker process (hashed by identity)."""

    process: Any
    """The ``multiprocessing`` process."""
    conn: Connection
    """The parent's end of its pipe."""
    started: float
    """``time.monotonic()`` when it was spawned."""


def spawn(ctx: Any, name: str, target: Callable[..., None], args: tuple) -> Worker:
    """Start ``target(conn, *args)`` in a daemonic process of context ``ctx``."""
    parent, child = ctx.Pipe(duplex=True)
    process = ctx.Process(target=target, name=name, daemon=True, args=(child, *args))
    process.start()
    child.close()
    return Worker(process, parent, time.monotonic())


def has_ended(process: Any) -> bool:
    """Whether ``process`` has ended (its sentinel says so even before it can be reaped)."""
    return bool(wait([process.sentinel], timeout=0))


EXIT_WAIT_S = 1.0
"""How long :func:`exit_reason` waits for a process whose pipe broke to be reaped: the kernel closes
a killed process's pipe before its exit status can be read."""


def exit_reason(process: Any) -> str:
    """``killed by SIGKILL``, ``exit code 1`` or ``still running`` (for a process believed dead: its
    status is waited for up to :data:`EXIT_WAIT_S`)."""
    code = process.exitcode
    if code is None:
        process.join(EXIT_WAIT_S)
        code = process.exitcode
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


def start_failure(worker: Worker) -> str | None:
    """Once ``worker``'s pipe or sentinel is ready: ``None`` if it says it is ready, else why it is not."""
    message: Any = None
    if worker.conn.poll():
        try:
            message = worker.conn.recv()
        except (OSError, EOFError):
            pass
    if message == READY:
        return None
    if isinstance(message, tuple) and message[:1] == ("failed",):
        return f"could not start: {message[1]}"
    return f"could not start ({exit_reason(worker.process)})"


def await_start(worker: Worker) -> str | None:
    """Wait (at most :data:`START_TIMEOUT_S`) for ``worker`` to start: ``None``, or why it did not."""
    if not wait([worker.conn, worker.process.sentinel], timeout=START_TIMEOUT_S):
        return f"could not start within {START_TIMEOUT_S:g} s"
    return start_failure(worker)


def end(worker: Worker) -> None:
    """Kill ``worker``'s process if it runs, reap it and close its pipe (once per worker: a second
    close would close whatever file has taken the descriptor's number since)."""
    if worker.process.is_alive():
        worker.process.kill()
    worker.process.join(STOP_TIMEOUT_S)
    worker.conn.close()


class Keeper:
    """A pool's processes outside its service: those starting, the ready spares, and the watch on
    the pool's idle ones.

    The pool :meth:`order`\\ s a worker for each one it lacks; the keeper hands it over through
    ``deliver`` (a ready spare at once, in the ordering thread; else the next to start), and keeps
    ``spares`` more ready. Its thread starts processes (one spare at a time, and none while an
    order waits: an order's process first), retries one that failed to start after
    :data:`RESTART_BACKOFF_S`, replaces a spare that dies, and calls ``ended`` for each worker of
    ``idle()`` whose process ends.
    """

    def __init__(self, what: str, start: Callable[[], Worker], *, spares: int,
                 deliver: Callable[[Worker], bool], idle: Callable[[], list[Worker]],
                 ended: Callable[[Worker], None]) -> None:
        """``deliver(worker)`` puts a ready worker in service (``False``: the pool is closed, end it)."""
        if spares < 0:
            raise ValueError(f"spares must be 0 or more, got {spares}")
        self.what = what
        self.spares = spares
        self._start, self._deliver, self._idle, self._ended = start, deliver, idle, ended
        self._lock = threading.Lock()
        self._owed = 0
        self._starting: list[Worker] = []
        self._ready: list[Worker] = []
        self._failures = 0
        self._next_start = 0.0
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._keep, name=f"noe-{what.replace(' ', '-')}-keeper", daemon=True)
        self._thread.start()

    @property
    def spare_pids(self) -> list[int]:
        """Process ids of the ready spares."""
        with self._lock:
            return [w.process.pid for w in self._ready]

    def order(self, count: int = 1) -> None:
        """``count`` more workers for the pool: ready spares now, the others once started."""
        with self._lock:
            take = self._ready[:count]
            del self._ready[:count]
            self._owed += count - len(take)
        for worker in take:
            self._hand_over(worker)

    def close(self) -> None:
        """Stop the thread and end every process not handed over."""
        self._closed.set()
        self._thread.join(STOP_TIMEOUT_S + WATCH_S)
        with self._lock:
            left, self._starting, self._ready = [*self._starting, *self._ready], [], []
        for worker in left:
            end(worker)

    def _hand_over(self, worker: Worker) -> None:
        if not self._deliver(worker):
            end(worker)

    def _keep(self) -> None:
        while not self._closed.is_set():
            self._start_missing()
            with self._lock:
                starting, ready = list(self._starting), list(self._ready)
            idle = self._idle()
            try:
                signalled = set(wait([w.conn for w in starting] + [w.process.sentinel for w in starting + ready + idle],
                                     timeout=WATCH_S))
            except (OSError, ValueError):  # a pipe closed under the wait: its worker was stopped meanwhile
                continue
            now = time.monotonic()
            for worker in starting:
                if worker.conn in signalled or worker.process.sentinel in signalled:
                    self._started(worker, start_failure(worker))
                elif now - worker.started > START_TIMEOUT_S:
                    self._started(worker, f"could not start within {START_TIMEOUT_S:g} s")
            for worker in ready:
                if worker.process.sentinel in signalled:
                    self._spare_ended(worker)
            for worker in idle:
                if worker.process.sentinel in signalled:
                    self._ended(worker)

    def _start_missing(self) -> None:
        """Start a process for each order not being started yet; with none waiting, one spare short."""
        with self._lock:
            count = self._owed - len(self._starting)
            if count <= 0 and not self._owed and not self._starting and len(self._ready) < self.spares:
                count = 1
            if count <= 0 or time.monotonic() < self._next_start or self._closed.is_set():
                return
        for _ in range(count):
            try:
                worker = self._start()
            except OSError as exc:  # no process to be had now (a pid or file limit): later
                with self._lock:
                    self._next_start = time.monotonic() + RESTART_BACKOFF_S[-1]
                log.error("cannot start a %s: %s; trying again in %g s", self.what, exc, RESTART_BACKOFF_S[-1])
                return
            with self._lock:
                self._starting.append(worker)

    def _started(self, worker: Worker, failure: str | None) -> None:
        """A starting worker said it is ready (``failure`` None), or not: hand it over or keep it, or retry."""
        with self._lock:
            self._starting.remove(worker)
            if failure is None:
                self._failures = 0
                owed = self._owed > 0
                if owed:
                    self._owed -= 1
                else:
                    self._ready.append(worker)
            else:
                self._failures += 1
                wait_s = RESTART_BACKOFF_S[min(self._failures, len(RESTART_BACKOFF_S)) - 1]
                self._next_start = time.monotonic() + wait_s
        if failure is None:
            if owed:
                self._hand_over(worker)
            return
        end(worker)
        if not self._closed.is_set():
            log.error("%s %s %s; trying again in %g s", self.what, worker.process.pid, failure, wait_s)

    def _spare_ended(self, worker: Worker) -> None:
        with self._lock:
            if worker not in self._ready:
                return  # ordered meanwhile: the pool's now
            self._ready.remove(worker)
        end(worker)
        log.warning("spare %s %s ended (%s); starting another", self.what, worker.process.pid,
                    exit_reason(worker.process))
