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
    """``workers`` threads and a line of at most ``waiting`` jobs behind them, served in turns by client."""

    def __init__(self, name: str, workers: int, waiting: int) -> None:
        self.name = name
        """What its jobs are, in a refusal: ``plan queries``, ``policy plans``."""
        self.workers = workers
        self.capacity = workers + waiting
        """Jobs it takes in hand (running or waiting) at most."""
        self._pool = cf.ThreadPoolExecutor(workers, thread_name_prefix=f"noe-{name.replace(' ', '-')}")
        self._room = threading.BoundedSemaphore(self.capacity)
        self._lock = threading.Lock()
        self._lines: dict[str | None, deque[_Job]] = {}
        """Each client's jobs not started yet, in the order they came."""
        self._turns: deque[str | None] = deque()
        """The clients with jobs in line, the next to be served first."""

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
        with self._lock:
            if not self._turns:
                return  # cancelled at shutdown
            client = self._turns.popleft()
            line = self._lines[client]
            job = line.popleft()
            if line:
                self._turns.append(client)  # its next job waits for the others' turns
            else:
                del self._lines[client]
        if not job.future.set_running_or_notify_cancel():
            return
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
