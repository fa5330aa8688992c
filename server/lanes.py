"""Lanes: thread pools with a bounded line, taken in turns by client, so that overload is refused
at once instead of queued, and one client's many requests do not queue the others' behind them.

A :class:`concurrent.futures.ThreadPoolExecutor` queues without limit: under a flood every query
waits behind every other, memory grows, and by the time one is answered its client has long given
up. A :class:`Lane` takes at most ``workers + waiting`` jobs in hand; :meth:`Lane.submit` refuses
one more (returns ``None``) and the caller answers it "busy" straight away, which a client can
retry elsewhere or later. The jobs in line wait in one line per client (the one of
:func:`server.clients.acting_for` where they were submitted), and a free thread takes the first
job of the client whose turn it is, round robin: a client with 20 plans in line and one with 1
each get every other thread, not the order they came in.

Turns bound how long a job waits in line, not how much of the machine one client uses: a thread
that comes free takes the flooding client's next job whenever nobody else has one in line, and a
running job cannot be taken back, so a flood would keep every thread (and the CPU they share)
busy. A lane with ``per_client`` therefore runs at most that many jobs of one client at once;
its other jobs wait in line, skipped by the turns, until one of its running jobs ends.
Work of no client (``None``) is never capped.
"""

from __future__ import annotations

import concurrent.futures as cf
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .clients import current_client
from .errors import RequestError

RETRY_AFTER_S = 1
"""What a "busy" answer tells the client to wait before it tries again (HTTP ``Retry-After``)."""


class Busy(RequestError):
    """The server is too busy for this request now: a 503 that says when to try again."""

    def __init__(self, message: str) -> None:
        super().__init__(f"busy: {message}; try again in {RETRY_AFTER_S} s", 503)
        self.retry_after_s = RETRY_AFTER_S


class Lane:
    """``workers`` threads and a line of at most ``waiting`` jobs behind them, served in turns by
    client, at most ``per_client`` of one client's jobs running at once (``None``: no cap)."""

    def __init__(self, name: str, workers: int, waiting: int, per_client: int | None = None) -> None:
        if per_client is not None and per_client < 1:
            raise ValueError(f"per_client must be at least 1, got {per_client}")
        self.name = name
        """What its jobs are, in a refusal: ``plan queries``, ``policy plans``."""
        self.workers = workers
        self.capacity = workers + waiting
        """Jobs it takes in hand (running or waiting) at most."""
        self.per_client = per_client
        """Jobs of one client that may run at once (``None``: as many as there are threads)."""
        self._pool = cf.ThreadPoolExecutor(workers, thread_name_prefix=f"noe-{name.replace(' ', '-')}")
        self._room = threading.BoundedSemaphore(self.capacity)
        self._lock = threading.Lock()
        self._lines: dict[str | None, deque[_Job]] = {}
        """Each client's jobs not started yet, in the order they came."""
        self._turns: deque[str | None] = deque()
        """The clients with jobs in line, the next to be served first."""
        self._running: dict[str, int] = {}
        """Each client's jobs running now."""
        self._owed = 0
        """Runs that found only capped clients' jobs in line: the next thread to end a job takes one."""

    def submit(self, fn: Callable[..., Any], *args: Any) -> cf.Future | None:
        """``fn(*args)`` on the lane's threads, in the line of the current client, or ``None`` if the lane is full."""
        if not self._room.acquire(blocking=False):
            return None
        try:
            future = self._enqueue(fn, args)
        except BaseException:
            self._room.release()
            raise
        future.add_done_callback(lambda _: self._room.release())
        return future

    def submit_uncounted(self, fn: Callable[..., Any], *args: Any) -> cf.Future:
        """``fn(*args)`` in line whatever its length, not counted in it: for work bounded elsewhere."""
        return self._enqueue(fn, args)

    def running(self, client: str) -> int:
        """How many of ``client``'s jobs run now."""
        with self._lock:
            return self._running.get(client, 0)

    def waiting(self, client: str | None) -> int:
        """How many of ``client``'s jobs wait in line, not started."""
        with self._lock:
            return len(self._lines.get(client, ()))

    def busy(self) -> Busy:
        """The refusal of a job that :meth:`submit` could not take."""
        return Busy(f"{self.capacity} {self.name} in hand already")

    def shutdown(self, *, wait: bool = True, cancel_futures: bool = False) -> None:
        """Stop taking jobs; ``cancel_futures``: cancel the ones in line (their callers see them cancelled)."""
        if cancel_futures:
            with self._lock:
                waiting = [job.future for line in self._lines.values() for job in line]
            for future in waiting:
                future.cancel()
        self._pool.shutdown(wait=wait, cancel_futures=cancel_futures)

    def _enqueue(self, fn: Callable[..., Any], args: tuple) -> cf.Future:
        job, client = _Job(cf.Future(), fn, args), current_client()
        with self._lock:
            line = self._lines.get(client)
            if line is None:
                line = self._lines[client] = deque()
                self._turns.append(client)
            line.append(job)
        try:
            self._pool.submit(self._run_next)  # one run per job: each takes whichever job's turn it is
        except BaseException:  # shut down: the job leaves the line it never had a run for
            with self._lock:
                if job in self._lines.get(client, ()):
                    self._lines[client].remove(job)
                    if not self._lines[client]:
                        del self._lines[client]
                        self._turns.remove(client)
            raise
        return job.future

    def _run_next(self) -> None:
        """One run per job submitted: the job whose turn it is, and then, for each run owed, the next
        one that may start now (a capped client's job may once its running job has ended)."""
        job = self._take(None)
        while job is not None:
            self._run(job[1])
            job = self._take(job)

    def _take(self, done: tuple[str | None, _Job] | None) -> tuple[str | None, _Job] | None:
        """The next job that may start, counted running; ``done``: the job this thread has just run,
        whose end may let another start, for a run owed. None may start now: ``None``, and a run of
        its own (not ``done``) is owed to the line."""
        with self._lock:
            if done is not None:
                self._finish(done[0])
                if not self._owed:
                    return None
            for _ in range(len(self._turns)):
                client = self._turns.popleft()
                if self._capped(client):
                    self._turns.append(client)  # at its cap: its turn passes to the next client
                    continue
                line = self._lines[client]
                job = line.popleft()
                if line:
                    self._turns.append(client)  # its next job waits for the others' turns
                else:
                    del self._lines[client]
                if done is not None:
                    self._owed -= 1
                if client is not None:
                    self._running[client] = self._running.get(client, 0) + 1
                return client, job
            if self._turns and done is None:
                self._owed += 1  # every job in line is a capped client's: the end of one of theirs takes it
            return None

    def _capped(self, client: str | None) -> bool:
        return client is not None and self.per_client is not None and self._running.get(client, 0) >= self.per_client

    def _finish(self, client: str | None) -> None:
        if client is None:
            return
        left = self._running[client] - 1
        if left:
            self._running[client] = left
        else:
            del self._running[client]

    @staticmethod
    def _run(job: _Job) -> None:
        if not job.future.set_running_or_notify_cancel():
            return  # cancelled in line
        try:
            result = job.fn(*job.args)
        except BaseException as exc:  # noqa: BLE001 (the caller gets it from the future)
            job.future.set_exception(exc)
        else:
            job.future.set_result(result)


@dataclass(frozen=True)
class _Job:
    future: cf.Future
    fn: Callable[..., Any]
    args: tuple
