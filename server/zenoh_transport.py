"""The zenoh adapter: queryables and publications around a :class:`PlanningService`.

Key expressions under the prefix (default ``noe``), JSON payloads from :mod:`server.messages`:

- ``noe/plan``    queryable: :class:`PlanRequest` -> :class:`PlanReply`
- ``noe/health``  queryable: -> :class:`Health`
- ``noe/terrain`` queryable: -> :class:`TerrainReply`
- ``noe/schema``  queryable: -> the JSON Schema of every message (:func:`server.messages.schema_json`)
- ``noe/mission`` queryable: :class:`MissionRequest` -> the mission file's text (``models.mission``)
- ``noe/fly``     queryable: :class:`FlightRequest` -> :class:`FlightStarted`
- ``noe/vehicle/<id>/pose`` and ``noe/vehicle/<id>/plan``: publications of each flight
- ``noe/plan/progress/<request_id>``: a :class:`PlanProgress` after each plan of a policy rollout
  whose request chose its ``request_id``

Bad requests get ``reply_err`` with an :class:`ErrorReply` (:mod:`server.failures` says which
and what is logged); nothing a request does stops the server. zenoh runs queryable callbacks one
at a time (docs/CONVENTIONS.md, "Traps"), so each callback only hands its query to a thread pool,
which parses, plans and replies: a slow expert plan never holds up a policy plan, and a client
that has gone away only costs the reply that nobody reads.
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from .access import query_refusal
from .clients import zenoh_client
from .errors import RequestError
from .failures import failure_reply, new_request_id
from .flight import FlightManager
from .messages import (
    MAX_REQUEST_BYTES,
    FlightRequest,
    FlightStarted,
    Message,
    MessageError,
    PlanProgress,
    schema_json,
)
from .scaleout import announce_server, instance_key
from .service import PlanningService
from .session import ZenohSettings

log = logging.getLogger(__name__)

QUERY_WORKERS = 32
"""Queries answered at once; expert requests park a thread each while their worker process solves."""
REPLY_GRACE_S = 5.0
"""On close, how long queries in hand get to send their replies (503s, once the service is closed)."""

Handler = Callable[[bytes | None, str, str], Message | bytes | tuple[bytes, str]]
"""Answers a query from its payload, request id and client (:mod:`server.clients`): a message, JSON
already encoded, or a file's bytes and media type."""


class ZenohServer:
    """Opens the server's zenoh session and serves the wire interface until :meth:`close`."""

    def __init__(self, service: PlanningService, settings: ZenohSettings, token: str | None = None) -> None:
        import zenoh

        self._zenoh = zenoh
        self.service = service
        self.settings = settings
        self.token = token
        """The bearer token every query's attachment must carry (:mod:`server.access`); None: none asked."""
        self.prefix = settings.prefix
        self.session = settings.open()
        self._pool = cf.ThreadPoolExecutor(QUERY_WORKERS, thread_name_prefix="noe-query")
        self._in_hand: set[cf.Future] = set()
        self._in_hand_lock = threading.Lock()
        self.flights = FlightManager(service, self.publish)
        handlers: dict[str, Handler] = {
            "plan": lambda payload, request_id, client: service.plan_payload(payload, request_id, self._progress,
                                                                             client),
            "health": lambda _payload, _id, _client: service.health(),
            "terrain": lambda _payload, _id, _client: service.terrain(),
            "fly": self._fly,
            "schema": lambda _payload, _id, _client: schema_json(),
            "mission": lambda payload, _id, _client: service.mission_payload(payload),
        }
        # complete: with zenoh's default target a query on a shared key reaches one server, not all
        self._queryables = [
            self.session.declare_queryable(f"{self.prefix}/{name}", self._dispatcher(handler), complete=True)
            for name, handler in handlers.items()
        ] + [
            self.session.declare_queryable(instance_key(self.prefix, service.server_id, name),
                                           self._dispatcher(handlers[name]), complete=True)
            for name in ("plan", "health")
        ]
        self._token = announce_server(self.session, self.prefix, service.server_id)

    def _dispatcher(self, handler: Handler) -> Callable[[Any], None]:
        def on_query(query: Any) -> None:
            future = self._pool.submit(self._answer, handler, query)
            with self._in_hand_lock:
                self._in_hand.add(future)
            future.add_done_callback(self._answered)

        return on_query

    def _answered(self, future: cf.Future) -> None:
        with self._in_hand_lock:
            self._in_hand.discard(future)

    def _answer(self, handler: Handler, query: Any) -> None:
        request_id = new_request_id()
        encoding = self._zenoh.Encoding.APPLICATION_JSON
        try:
            try:
                if (refusal := query_refusal(query, self.token)) is not None:
                    raise RequestError(refusal, 401)
                payload = query.payload.to_bytes() if query.payload is not None else None
                answer = handler(payload, request_id, zenoh_client(query))
                if isinstance(answer, tuple):  # a file's text and its media type
                    answer, media = answer
                    encoding = self._zenoh.Encoding(media)
                reply = answer if isinstance(answer, bytes) else answer.to_json()
            except Exception as exc:  # noqa: BLE001 (a request must never take the server down)
                _status, error = failure_reply(exc, request_id, str(query.key_expr))
                query.reply_err(error.to_json(), encoding=encoding)
            else:
                query.reply(query.key_expr, reply, encoding=encoding)
        except self._zenoh.ZError as exc:  # the session is closing, or the query is gone
            log.debug("request %s: no reply sent: %s", request_id, exc)
        finally:
            query.drop()

    def _fly(self, payload: bytes | None, _request_id: str, client: str) -> FlightStarted:
        try:
            request = FlightRequest.from_json(payload, max_bytes=MAX_REQUEST_BYTES)
        except MessageError as exc:
            raise RequestError.of(exc) from None
        vehicle_id = self.flights.start(request, client)
        base = f"{self.prefix}/vehicle/{vehicle_id}"
        return FlightStarted(vehicle_id, f"{base}/pose", f"{base}/plan")

    def _progress(self, progress: PlanProgress) -> None:
        self.publish(f"plan/progress/{progress.request_id}", progress)

    def publish(self, suffix: str, message: Message) -> None:
        """Put ``message`` on ``<prefix>/<suffix>``; once the session is closing, nobody is told."""
        try:
            self.session.put(f"{self.prefix}/{suffix}", message.to_json(),
                             encoding=self._zenoh.Encoding.APPLICATION_JSON)
        except self._zenoh.ZError as exc:  # closed under a flight's final pose: no traceback for it
            log.debug("%s not published: %s", suffix, exc)

    def close(self, grace_s: float = REPLY_GRACE_S) -> None:
        """Stop flights, take no more queries, give flights and the queries in hand ``grace_s`` in all
        to end and reply, close the session. Close the service first (``server.cli.shut_down``), so
        that they reply at once."""
        deadline = time.monotonic() + grace_s
        self.flights.close(grace_s)
        self._token.undeclare()
        for queryable in self._queryables:
            queryable.undeclare()
        with self._in_hand_lock:
            in_hand = list(self._in_hand)
        cf.wait(in_hand, timeout=max(0.0, deadline - time.monotonic()))
        self._pool.shutdown(wait=False, cancel_futures=True)
        self.session.close()
