"""Lanes: thread pools with a bounded line, so that overload is refused at once instead of queued.

A :class:`concurrent.futures.ThreadPoolExecutor` queues without limit: under a flood every query
waits behind every other, memory grows, and by the time one is answered its client has long given
up. A :class:`Lane` takes at most ``workers + waiting`` jobs in hand; :meth:`Lane.submit` refuses
one more (returns ``None``) and the caller answers it "busy" straight away, which a client can
retry elsewhere or later.
"""

from __future__ import annotations

import concurrent.futures as cf
import threading
from collections.abc import Callable
from typing import Any

from .errors import RequestError

RETRY_AFTER_S = 1
"""What a "busy" answer tells the client to wait before it tries again (HTTP ``Retry-After``)."""


class Busy(RequestError):
    """The server is too busy for this request now: a 503 that says when to try again."""

    def __init__(self, message: str) -> None:
        super().__init__(f"busy: {message}; try again in {RETRY_AFTER_S} s", 503)
        self.retry_after_s = RETRY_AFTER_S


class Lane:
    """``workers`` threads and a line of at most ``waiting`` jobs behind them."""

    def __init__(self, name: str, workers: int, waiting: int) -> None:
        self.name = name
        """What its jobs are, in a refusal: ``plan queries``, ``policy plans``."""
        self.workers = workers
        self.capacity = workers + waiting
        """Jobs it takes in hand (running or waiting) at most."""
        self._pool = cf.ThreadPoolExecutor(workers, thread_name_prefix=f"noe-{name.replace(' ', '-')}")
        self._room = threading.BoundedSemaphore(self.capacity)

    def submit(self, fn: Callable[..., Any], *args: Any) -> cf.Future | None:
        """``fn(*args)`` on the lane's threads, or ``None`` if its line is full."""
        if not self._room.acquire(blocking=False):
            return None
        try:
            future = self._pool.submit(fn, *args)
        except BaseException:
            self._room.release()
            raise
        future.add_done_callback(lambda _: self._room.release())
        return future

    def submit_uncounted(self, fn: Callable[..., Any], *args: Any) -> cf.Future:
        """``fn(*args)`` in line whatever its length, not counted in it: for work bounded elsewhere."""
        return self._pool.submit(fn, *args)

    def busy(self) -> Busy:
        """The refusal of a job that :meth:`submit` could not take."""
        return Busy(f"{self.capacity} {self.name} in hand already")

    def shutdown(self, *, wait: bool = True, cancel_futures: bool = False) -> None:
        self._pool.shutdown(wait=wait, cancel_futures=cancel_futures)
