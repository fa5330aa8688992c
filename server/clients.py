"""Per-client limits: no one client may hold more than its share of the expert's line or the flights.

What counts as a client is the transport's to say, as a string it passes with each request:

- HTTP: the peer's IP address (``http:127.0.0.1``), so every program on one host is one client;
- zenoh: the zenoh id of the session that sent the query (``zenoh:<zid>``), which a query carries
  when its sender attaches its source info (:class:`server.client.NoeClient` does); queries
  without it are one client together (``zenoh:anonymous``). A zenoh client can claim any id it
  likes, so over zenoh this is fairness among cooperating clients, not a defence (that is zenoh's
  own access control).

Requests built in Python (a flight's own plan, tests, benchmarks) name no client and are not limited.
Work a request hands to a :class:`server.lanes.Lane` waits in its client's line: the service runs a
request :func:`acting_for` its client, and the lane reads :func:`current_client` where it is submitted.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from typing import Any

from .errors import RequestError

EXPERT_PER_CLIENT = 4
"""Expert requests one client may have in flight (waiting in line or planning) at once."""
FLIGHTS_PER_CLIENT = 8
"""Vehicles one client may have flying at once (of ``server.flight.MAX_FLIGHTS``)."""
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
