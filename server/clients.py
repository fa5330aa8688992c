"""Per-client limits: no one client may hold more than its share of the expert's line or the flights.

What counts as a client is the transport's to say, as a string it passes with each request:

- HTTP: the peer's IP address (``http:127.0.0.1``), so every program on one host is one client;
- zenoh: the zenoh id of the session that sent the query (``zenoh:<zid>``), which a query carries
  when its sender attaches its source info (:class:`server.client.NoeClient` does); queries
  without it are one client together (``zenoh:anonymous``). A zenoh client can claim any id it
  likes, so over zenoh this is fairness among cooperating clients, not a defence (that is zenoh's
  own access control).

Requests built in Python (a flight's own plan, tests, benchmarks) name no client and are not limited.
Before anything else a transport does with a query, :class:`QueryRate` holds each client to a steady
rate of queries with a burst above it, so that a flood of cheap queries (health, malformed payloads)
is refused at once instead of being decoded and answered one by one on the CPU honest plans need.
Work a request hands to a :class:`server.lanes.Lane` waits in its client's line: the service runs a
request :func:`acting_for` its client, and the lane reads :func:`current_client` where it is submitted.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Any

from .errors import RequestError

EXPERT_PER_CLIENT = 4
"""Expert requests one client may have in flight (waiting in line or planning) at once."""
FLIGHTS_PER_CLIENT = 8
"""Vehicles one client may have flying at once (of ``server.flight.MAX_FLIGHTS``)."""
QUERIES_PER_CLIENT_S = 50.0
"""Queries one client may send a second on average: above an honest client's (one client's policy
plans run one at a time on 2 cores, tens of milliseconds each; health comes every few seconds), and
low enough that a flood of cheap queries within it leaves the others' plans their CPU on 2 cores
(docs/server.md, "Hostile clients": 200 a second still slowed them 2.3x)."""
BURST_S = 2.0
"""A client's burst: this many seconds of its rate at once, after it was quiet."""
ANONYMOUS_ZENOH = "zenoh:anonymous"
"""The client of every zenoh query that carries no source id."""

_CLIENT: ContextVar[str | None] = ContextVar("noe_client", default=None)


@contextmanager
def acting_for(client: str | None) -> Iterator[None]:
    """While the block runs in this thread, the work it submits is ``client``'s (``None``: nobody's)."""
    token = _CLIENT.set(client)
    try:
        yield
    finally:
        _CLIENT.reset(token)


def current_client() -> str | None:
    """The client this thread acts for now (:func:`acting_for`), or ``None``."""
    return _CLIENT.get()


class ClientLimit:
    """At most ``limit`` things of one kind in flight per client; thread-safe."""

    def __init__(self, what: str, limit: int) -> None:
        self.what = what
        """What is counted, in the refusal: ``expert requests in flight``, ``vehicles flying``."""
        self.limit = limit
        self._held: dict[str, int] = {}
        self._lock = threading.Lock()

    def acquire(self, client: str | None) -> None:
        """Count one more for ``client`` (``None``: not limited), or refuse with a 429."""
        if client is None:
            return
        with self._lock:
            held = self._held.get(client, 0)
            if held >= self.limit:
                raise RequestError(f"client {client} has {held} {self.what} already (at most {self.limit} "
                                   "per client); try again when one has finished", 429)
            self._held[client] = held + 1

    def release(self, client: str | None) -> None:
        if client is None:
            return
        with self._lock:
            left = self._held.get(client, 0) - 1
            if left > 0:
                self._held[client] = left
            else:
                self._held.pop(client, None)

    @contextmanager
    def hold(self, client: str | None) -> Iterator[None]:
        """One for ``client`` while the block runs."""
        self.acquire(client)
        try:
            yield
        finally:
            self.release(client)

    def held(self, client: str) -> int:
        with self._lock:
            return self._held.get(client, 0)


def zenoh_client(query: Any) -> str:
    """The client a zenoh query comes from: its sender session's zenoh id, if it says."""
    info = query.source_info
    return ANONYMOUS_ZENOH if info is None else f"zenoh:{info.source_id.zid}"


class QueryRate:
    """A token bucket per client: ``per_s`` queries a second, ``burst`` at once; thread-safe.

    A bucket is forgotten once it would be full again (its client was quiet for ``burst / per_s``
    seconds), which changes nothing it decides, so only the clients of the last few seconds are kept.
    """

    def __init__(self, per_s: float, burst: float | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not per_s > 0:
            raise ValueError(f"per_s must be positive, got {per_s}")
        self.per_s = per_s
        self.burst = per_s * BURST_S if burst is None else burst
        if not self.burst >= 1:
            raise ValueError(f"burst must be at least 1, got {self.burst}")
        self._clock = clock
        self._buckets: dict[str, tuple[float, float]] = {}
        """client -> (tokens left, when they were counted)."""
        self._lock = threading.Lock()
        self._swept = clock()

    @property
    def refill_s(self) -> float:
        """How long an empty bucket takes to be full again."""
        return self.burst / self.per_s

    def allow(self, client: str) -> bool:
        """Whether ``client`` may send one more query now (and count it if so)."""
        now = self._clock()
        with self._lock:
            tokens, at = self._buckets.get(client, (self.burst, now))
            tokens = min(self.burst, tokens + (now - at) * self.per_s)
            allowed = tokens >= 1.0
            self._buckets[client] = (tokens - 1.0 if allowed else tokens, now)
            if now - self._swept > self.refill_s:
                self._buckets = {c: (t, a) for c, (t, a) in self._buckets.items() if now - a < self.refill_s}
                self._swept = now
        return allowed

    def tracked(self) -> int:
        """Buckets kept now."""
        with self._lock:
            return len(self._buckets)

    def refusal(self, client: str) -> str:
        """The reason a query over the rate is refused, for its busy reply."""
        return f"client {client} sends more than {self.per_s:g} queries a second (a burst of {self.burst:g})"
