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
at a time (docs/CONVENTIONS.md, "Traps"), so each callback only hands its query to a lane
(:mod:`server.lanes`), whose threads parse, plan and reply: plans on one, health, terrain and fly
on a small one of their own, so that those answer however busy planning is. A lane's line is
bounded: a query beyond it is answered ``busy`` at once, and one that waited longer than its
client waits is answered ``busy`` without being worked on. Before any of that, a query from a client
over its rate (:class:`server.clients.QueryRate`) is held unread for :data:`REFUSAL_DELAY_S`, then
answered ``busy``: answered at once (or dropped), a client flooding back to back would only send
faster, as fast as the server refuses (measured in docs/server.md, "Hostile clients").
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .access import query_refusal
from .client import DEFAULT_PLAN_WAIT_S, QUERY_MARGIN_S
from .clients import QueryRate, acting_for, zenoh_client
from .errors import RequestError
from .failures import failure_reply, new_request_id
from .flight import FlightManager
from .lanes import Busy, Lane
from .messages import (
    MAX_MISSION_BYTES,
    MAX_REQUEST_BYTES,
    FlightRequest,
    FlightStarted,
    Message,
    MessageError,
    PlanProgress,
    PlanReply,
    schema_json,
)
from .scaleout import announce_server, instance_key
from .service import PlanningService
from .session import ZenohSettings

log = logging.getLogger(__name__)

PLAN_WORKERS = 32
"""Plan queries answered at once; an expert request parks a thread while its worker process solves."""
PLAN_WAITING = 64
"""Plan queries that may wait for a thread; one more is answered busy at once."""
CONTROL_WORKERS = 4
"""Threads of their own for health, terrain and fly, so that those answer however busy planning is."""
CONTROL_WAITING = 64
"""Health, terrain and fly queries that may wait for a thread."""
CONTROL_WAIT_S = 5.0
"""A health, terrain or fly query that waited longer than this for a thread is answered busy unworked
(a health check's client waits 5 s)."""
MAX_MESSAGE_BYTES = MAX_MISSION_BYTES + MAX_REQUEST_BYTES
"""The largest message the session assembles (zenoh's ``transport/link/rx/max_message_size``): the
largest request, a mission's path, with room for its framing; the transport should not gather a
gigabyte to refuse it."""
REFUSAL_DELAY_S = 1.0
"""How long a query over its client's rate is held before its busy reply, so that a client asking
back to back from N threads sends about N queries a second, not as many as can be refused."""
MAX_HELD = 1024
"""Queries over the rate held at once; one more is dropped unanswered (its sender's get ends empty)."""
REPLY_GRACE_S = 5.0
"""On close, how long queries in hand get to send their replies (503s, once the service is closed)."""


@dataclass(frozen=True)
class Incoming:
    """A query as its handler sees it."""

    payload: bytes | None
    request_id: str
    """Names the request in its reply, the metrics and the log."""
    client: str
    """Who sent it, for the per-client limits (:mod:`server.clients`)."""
    waited_s: float
    """How long it waited for a thread."""


Handler = Callable[[Incoming], Message | bytes | tuple[bytes, str]]
"""Answers a query: a message, JSON already encoded, or a file's bytes and media type."""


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
        self.session = settings.open(max_message_bytes=MAX_MESSAGE_BYTES)
        self._plans = Lane("plan queries", PLAN_WORKERS, PLAN_WAITING)
        self._control = Lane("health, terrain and fly queries", CONTROL_WORKERS, CONTROL_WAITING)
        self._rate = QueryRate(service.options.queries_per_client_s)
        self._held = HeldQueries(REFUSAL_DELAY_S, MAX_HELD,
                                 lambda query, reason: self._refuse(query, Busy(reason)))
        self._in_hand: set[cf.Future] = set()
        self._in_hand_lock = threading.Lock()
        self.flights = FlightManager(service, self.publish)
        service.router_connected = self.router_connected
        handlers: dict[str, tuple[Handler, Lane]] = {
            "plan": (self._plan, self._plans),
            "health": (lambda incoming: self._fresh(incoming, service.health), self._control),
            "terrain": (lambda incoming: self._fresh(incoming, service.terrain), self._control),
            "fly": (self._fly, self._control),
            "schema": (lambda _incoming: schema_json(), self._control),
            "mission": (lambda incoming: service.mission_payload(incoming.payload), self._plans),
        }
        # complete: with zenoh's default target a query on a shared key reaches one server, not all
        self._queryables = [
            self.session.declare_queryable(f"{self.prefix}/{name}", self._dispatcher(*handled_on), complete=True)
            for name, handled_on in handlers.items()
        ] + [
            self.session.declare_queryable(instance_key(self.prefix, service.server_id, name),
                                           self._dispatcher(*handlers[name]), complete=True)
            for name in ("plan", "health")
        ]
        self._token = announce_server(self.session, self.prefix, service.server_id)

    def router_connected(self) -> bool | None:
        """Whether the session reaches a router now; ``None`` where it connects to none (a lone peer
        or the router itself), so a server cut off from its router says so in health."""
        if self.settings.mode == "router" or not self.settings.connect or self.session.is_closed():
            return None
        return bool(list(self.session.info.routers_zid()))

    def _dispatcher(self, handler: Handler, lane: Lane) -> Callable[[Any], None]:
        def on_query(query: Any) -> None:
            client = zenoh_client(query)
            if not self._rate.allow(client):
                if not self._held.hold(query, self._rate.refusal(client)):
                    query.drop()
                return
            with acting_for(client):  # in the line of its sender (server.lanes)
                future = lane.submit(self._answer, handler, query, time.monotonic())
            if future is None:
                self._refuse(query, lane.busy())
                return
            with self._in_hand_lock:
                self._in_hand.add(future)
            future.add_done_callback(self._answered)

        return on_query

    def _answered(self, future: cf.Future) -> None:
        with self._in_hand_lock:
            self._in_hand.discard(future)

    def _answer(self, handler: Handler, query: Any, received: float) -> None:
        request_id = new_request_id()
        try:
            if (refusal := query_refusal(query, self.token)) is not None:
                raise RequestError(refusal, 401)
            payload = query.payload.to_bytes() if query.payload is not None else None
            answer = handler(Incoming(payload, request_id, zenoh_client(query), time.monotonic() - received))
            encoding = self._zenoh.Encoding.APPLICATION_JSON
            if isinstance(answer, tuple):  # a file's text and its media type
                answer, media = answer
                encoding = self._zenoh.Encoding(media)
            reply = answer if isinstance(answer, bytes) else answer.to_json()
        except Exception as exc:  # noqa: BLE001 (a request must never take the server down)
            self._refuse(query, exc, request_id)
            return
        try:
            query.reply(query.key_expr, reply, encoding=encoding)
        except self._zenoh.ZError as exc:  # the session is closing, or the query is gone
            log.debug("request %s: no reply sent: %s", request_id, exc)
        finally:
            query.drop()

    def _refuse(self, query: Any, exc: BaseException, request_id: str | None = None) -> None:
        """Answer ``query`` with the error reply for ``exc``."""
        request_id = request_id or new_request_id()
        _status, error = failure_reply(exc, request_id, str(query.key_expr))
        try:
            query.reply_err(error.to_json(), encoding=self._zenoh.Encoding.APPLICATION_JSON)
        except self._zenoh.ZError as exc_reply:
            log.debug("request %s: no reply sent: %s", request_id, exc_reply)
        finally:
            query.drop()

    def _plan(self, incoming: Incoming) -> PlanReply:
        """A plan query, unless it waited longer than its client does (the client's rule: its
        budget + :data:`server.client.QUERY_MARGIN_S`): then it is answered busy, not planned."""
        request = self.service.decode_plan(incoming.payload)
        client_waits_s = (request.timeout_s or DEFAULT_PLAN_WAIT_S) + QUERY_MARGIN_S
        if incoming.waited_s > client_waits_s:
            raise Busy(f"the query waited {incoming.waited_s:.1f} s for a thread, longer than its client waits")
        return self.service.plan(request, incoming.request_id, self._progress, incoming.client)

    def _fresh(self, incoming: Incoming, answer: Callable[[], Message]) -> Message:
        if incoming.waited_s > CONTROL_WAIT_S:
            raise Busy(f"the query waited {incoming.waited_s:.1f} s for a thread")
        return answer()

    def _fly(self, incoming: Incoming) -> FlightStarted:
        if incoming.waited_s > CONTROL_WAIT_S:
            raise Busy(f"the query waited {incoming.waited_s:.1f} s for a thread")
        try:
            request = FlightRequest.from_json(incoming.payload, max_bytes=MAX_REQUEST_BYTES)
        except MessageError as exc:
            raise RequestError.of(exc) from None
        vehicle_id = self.flights.start(request, incoming.client)
        base = f"{self.prefix}/vehicle/{vehicle_id}"
        return FlightStarted(vehicle_id, f"{base}/pose", f"{base}/plan", vehicle=request.vehicle)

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
        self._held.close()
        cf.wait(in_hand, timeout=max(0.0, deadline - time.monotonic()))
        for lane in (self._plans, self._control):
            lane.shutdown(wait=False, cancel_futures=True)
        self.session.close()


class HeldQueries:
    """Queries waiting ``delay_s`` for their refusal, at most ``most`` at once, answered in order by
    a thread of their own with ``answer(query, reason)``."""

    def __init__(self, delay_s: float, most: int, answer: Callable[[Any, str], None]) -> None:
        self.delay_s = delay_s
        self.most = most
        self._answer = answer
        self._held: deque[tuple[float, Any, str]] = deque()
        self._changed = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="noe-held-queries", daemon=True)
        self._thread.start()

    def hold(self, query: Any, reason: str) -> bool:
        """Hold ``query`` for its refusal; False where ``most`` are held already or it is closed."""
        with self._changed:
            if self._closed or len(self._held) >= self.most:
                return False
            self._held.append((time.monotonic() + self.delay_s, query, reason))
            self._changed.notify()
        return True

    def _run(self) -> None:
        while True:
            with self._changed:
                if not self._held:
                    if self._closed:
                        return
                    self._changed.wait()
                    continue
                due, query, reason = self._held[0]
                if not self._closed and (wait_s := due - time.monotonic()) > 0:
                    self._changed.wait(wait_s)
                    continue
                self._held.popleft()
            self._answer(query, reason)

    def close(self, timeout_s: float = 1.0) -> None:
        """Answer every query still held now, and end the thread."""
        with self._changed:
            self._closed = True
            self._changed.notify()
        self._thread.join(timeout_s)
