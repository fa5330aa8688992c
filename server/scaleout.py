"""Several planning servers on one zenoh network: each request answered once, the load spread.

What zenoh 1.10 does on its own, measured with two queryables on one key behind a router (and in
a peer mesh): a ``get`` reaches *every* matching queryable unless they declare themselves
``complete``; then the default target ``BEST_MATCHING`` sends it to exactly one — always the same
one, the nearest. Reply consolidation (``AUTO``/``LATEST``) only drops duplicate *replies* after
every server has done the work. So zenoh alone either duplicates work or does not spread it.

The choice here:

- every server serves the shared ``<prefix>/plan`` as a *complete* queryable, so any client in any
  language, with the default target, is answered once by one server;
- every server also serves ``<prefix>/server/<server_id>/plan`` and holds the liveliness token
  ``<prefix>/server/<server_id>`` while it is up (zenoh withdraws it when the session ends, even
  if the process dies);
- :class:`ServerPool`, inside :class:`server.client.NoeClient`, follows those tokens and sends each
  plan to the live server with the fewest of *this client's* requests in flight (ties go round
  robin), so one client's concurrent expert plans land on different servers. With no token seen
  (an older server) it uses the shared key.
"""

from __future__ import annotations

import itertools
import threading
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from .messages import Health, MessageError


def new_server_id() -> str:
    """A short random id naming one server process on the network."""
    return uuid.uuid4().hex[:12]


def instance_key(prefix: str, server_id: str, name: str) -> str:
    """The key one server alone answers on, e.g. ``noe/server/3f2a.../plan`` (what :meth:`ServerPool.route` names)."""
    return f"{prefix}/server/{server_id}/{name}"


def liveliness_key(prefix: str, server_id: str) -> str:
    """The liveliness token a server holds while it is up."""
    return f"{prefix}/server/{server_id}"


def announce_server(session: Any, prefix: str, server_id: str) -> Any:
    """Declare the server's liveliness token; undeclare it (or close the session) to leave the pool."""
    return session.liveliness().declare_token(liveliness_key(prefix, server_id))


class ServerPool:
    """The live planning servers under a prefix, and which of them gets this client's next request."""

    def __init__(self, session: Any, prefix: str, attachment: str | None = None) -> None:
        self.prefix = prefix
        """Key prefix the servers announce themselves under."""
        self._attachment = attachment
        """Sent with each query: the client's ``Bearer <token>`` (:mod:`server.access`)."""
        self._lock = threading.Lock()
        self._in_flight: dict[str, int] = {}
        self._turn = itertools.count()
        self._subscriber = session.liveliness().declare_subscriber(
            f"{prefix}/server/*", self._on_token, history=True)
        self._session = session

    def _on_token(self, sample: Any) -> None:
        import zenoh

        server_id = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self._in_flight.pop(server_id, None)
            else:
                self._in_flight.setdefault(server_id, 0)

    def live(self) -> list[str]:
        """Ids of the servers whose tokens are up, sorted."""
        with self._lock:
            return sorted(self._in_flight)

    def _choose(self) -> str | None:
        with self._lock:
            if not self._in_flight:
                return None
            ids = sorted(self._in_flight)
            start = next(self._turn) % len(ids)
            rotated = ids[start:] + ids[:start]
            chosen = min(rotated, key=self._in_flight.__getitem__)
            self._in_flight[chosen] += 1
            return chosen

    def _release(self, server_id: str) -> None:
        with self._lock:
            if server_id in self._in_flight:
                self._in_flight[server_id] -= 1

    @contextmanager
    def route(self, name: str) -> Iterator[str]:
        """Where to send one ``name`` request, relative to the prefix (``server/<id>/plan``, or the
        shared ``plan`` when no server has announced itself); in flight until the block ends."""
        server_id = self._choose()
        if server_id is None:
            yield name
            return
        try:
            yield f"server/{server_id}/{name}"
        finally:
            self._release(server_id)

    def health_all(self, timeout_s: float = 5.0) -> list[Health]:
        """Every server's health (not only the nearest's), each carrying its ``server_id``."""
        import zenoh

        replies = self._session.get(f"{self.prefix}/health", target=zenoh.QueryTarget.ALL,
                                    consolidation=zenoh.ConsolidationMode.NONE, attachment=self._attachment,
                                    timeout=timeout_s)
        healths = []
        for reply in replies:
            if reply.ok is not None:
                try:
                    healths.append(Health.from_json(reply.ok.payload.to_bytes()))
                except MessageError:
                    continue
        return healths

    def close(self) -> None:
        self._subscriber.undeclare()
