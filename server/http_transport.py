"""The HTTP adapter: the standard library's threading server around a :class:`PlanningService`.

    curl -s localhost:8765/healthz
    curl -s -X POST localhost:8765/plan -d '{"planner": "ours", "start": {"x": 500, "y": 500},
                                             "goal": {"x": 560, "y": 540}}'
    curl -s localhost:8765/metrics                      # JSON; ?format=prometheus for Prometheus text

Routes: ``POST /plan`` (same JSON as ``noe/plan``), ``POST /mission`` (the file's text, with its
media type), ``GET /healthz``, ``GET /metrics``,
``GET /terrain``, ``GET /schema`` (the JSON Schema of every message). Errors are an :class:`ErrorReply` with a status code: 400 bad request,
404/405 wrong route or method, 413 oversized body, 503 planner not loaded, 504 timeout, 500 bug
(:mod:`server.failures` decides, and logs a bug once, in one line). Each request gets its own
thread, so a slow expert plan holds up nobody else.

The edges, all answered with JSON and none with a traceback in the log:

- ``Content-Length`` missing, negative or zero: an empty body (400); not an integer: 400; over
  ``MAX_REQUEST_BYTES``: 413 without reading the body, and the connection is closed.
- a request (line, headers and body) that has not all arrived within
  :attr:`~server.http_limits.HttpLimits.request_deadline_s`, however slowly its bytes trickle, or a
  reply not read within ``reply_deadline_s``: the connection is closed without a reply; a client
  that disconnects mid-request costs only its own thread. Past
  :attr:`~server.http_limits.HttpLimits.max_connections`, the longest-receiving connection makes
  room, or the new one gets a 503 with ``Retry-After`` (:mod:`server.http_limits`); so does a
  request whose host sends more than its rate of requests (:class:`server.clients.QueryRate`).
- a request whose ``Host`` is a name not allowed (DNS rebinding), whose ``Origin`` is not allowed
  (a web page), or without the bearer token the server was given: 403 / 401, before its body is
  read (:mod:`server.access`).
- a request line or headers that are not HTTP: the standard library's 400 / 414 / 431 / 501,
  with an :class:`ErrorReply` body.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any
from urllib.parse import parse_qs, urlsplit

from .access import HttpAccess
from .clients import QueryRate
from .failures import failure_reply, new_request_id
from .http_limits import ConnectionGuard, HttpLimits, Phase, refuse_busy
from .lanes import Busy
from .messages import MAX_MISSION_BYTES, MAX_REQUEST_BYTES, ErrorReply, Message, schema_json
from .service import PlanningService

log = logging.getLogger(__name__)

REPLY_GRACE_S = 5.0
"""On close, how long requests in hand get to send their replies."""


class HttpServer:
    """Serves HTTP on ``host:port`` from a background thread until :meth:`close`."""

    def __init__(self, service: PlanningService, host: str = "127.0.0.1", port: int = 8765, *,
                 limits: HttpLimits | None = None, access: HttpAccess | None = None) -> None:
        limits = limits or HttpLimits()
        handler = type("NoeHandler", (_Handler,), {"service": service, "access": access or HttpAccess(),
                                                   "rate": QueryRate(service.options.queries_per_client_s),
                                                   "timeout": limits.request_deadline_s,
                                                   "terrain_body": _Once(service.terrain)})
        self._server = _Server((host, port), handler, guard=ConnectionGuard(limits))
        self.host, self.port = str(self._server.server_address[0]), int(self._server.server_address[1])
        self._thread = threading.Thread(target=self._server.serve_forever, name="noe-http", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    @property
    def open_connections(self) -> int:
        """Connections open now (each holds a thread), at most ``limits.max_connections``."""
        return self._server.guard.open_connections

    def close(self, grace_s: float = REPLY_GRACE_S) -> None:
        """Stop accepting requests, close the connections that have no request in hand (slow
        clients, idle kept-alive ones), give the others ``grace_s`` to reply, free the port. Close
        the service first (``server.cli.shut_down``), so that they reply at once."""
        self._server.shutdown()
        self._server.guard.cut("receiving")
        self._server.wait_idle(grace_s)
        self._server.guard.cut("receiving", "working", "sending")
        self._server.guard.close()
        self._server.server_close()
        self._thread.join()


class _Once:
    """A reply encoded on first use and kept: the terrain does not change while the server runs,
    and compressing the whole grid per ``GET /terrain`` costs a core for as long as it takes."""

    def __init__(self, make: Callable[[], Message]) -> None:
        self._make = make
        self._body: bytes | None = None
        self._lock = threading.Lock()

    def __call__(self) -> bytes:
        with self._lock:
            if self._body is None:
                self._body = self._make().to_json()
            return self._body


class _Server(ThreadingHTTPServer):
    request_queue_size = 128
    """Listen backlog; the standard library's 5 resets connections beyond a handful of clients."""
    daemon_threads = True

    def __init__(self, *args: Any, guard: ConnectionGuard, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.guard = guard
        self._busy = 0
        self._idle = threading.Condition()

    def process_request(self, request: Any, client_address: Any) -> None:
        """A thread for the connection if it is admitted; past the cap, a 503 and no thread."""
        if not self.guard.admit(request):
            log.debug("connection from %s refused: %d connections open", client_address[0],
                      self.guard.open_connections)
            refuse_busy(request, self.guard.limits.retry_after_s,
                        ErrorReply("the server is busy: too many connections, try again shortly").to_json())
            self.shutdown_request(request)
            return
        super().process_request(request, client_address)

    def process_request_thread(self, request: Any, client_address: Any) -> None:
        with self._idle:
            self._busy += 1
        try:
            super().process_request_thread(request, client_address)
        finally:
            self.guard.release(request)
            with self._idle:
                self._busy -= 1
                self._idle.notify_all()

    def wait_idle(self, timeout_s: float) -> None:
        """Wait until no connection is being served, or ``timeout_s``."""
        with self._idle:
            self._idle.wait_for(lambda: self._busy == 0, timeout_s)

    def handle_error(self, request: Any, client_address: Any) -> None:
        """A connection that failed outside a handler (reset, timed out): one line, not a traceback."""
        import sys

        exc = sys.exc_info()[1]
        if isinstance(exc, OSError):
            log.debug("connection from %s ended: %s", client_address, exc)
        else:
            failure_reply(exc or RuntimeError("unknown"), new_request_id(), f"connection from {client_address[0]}")


class _Handler(BaseHTTPRequestHandler):
    service: PlanningService
    access: HttpAccess
    rate: QueryRate
    terrain_body: _Once
    server: _Server
    protocol_version = "HTTP/1.1"

    # -- limits and access: each request is received under a deadline, then checked ---------

    def handle_one_request(self) -> None:
        self._phase("receiving")
        super().handle_one_request()

    def parse_request(self) -> bool:
        """The request line and headers; then refused if the connection was cut, by
        :class:`~server.access.HttpAccess`, or as busy if its host is over its rate
        (:class:`~server.clients.QueryRate`), before any body is read, so the connection closes."""
        if not super().parse_request():
            return False
        if self.server.guard.was_cut(self.connection):
            self.close_connection = True
            return False
        refusal = self.access.refusal(self.command, self.headers)
        if refusal is not None:
            self.close_connection = True
            status, message = refusal
            self._send(status, ErrorReply(message).to_json(),
                       headers={"WWW-Authenticate": 'Bearer realm="noe"'} if status == 401 else None)
            return False
        client = f"http:{self.client_address[0]}"  # server.clients: a peer address
        if not self.rate.allow(client):
            self.close_connection = True
            busy = Busy(self.rate.refusal(client))
            self._send(busy.status, ErrorReply(str(busy)).to_json(), headers={"Retry-After": str(busy.retry_after_s)})
            return False
        return True

    def do_OPTIONS(self) -> None:  # noqa: N802 (http.server's name)
        """A browser's preflight for an allowed origin (any other was refused by :meth:`parse_request`)."""
        self._send(204, b"", headers={"Access-Control-Allow-Methods": "GET, POST",
                                      "Access-Control-Allow-Headers": "Authorization, Content-Type",
                                      "Access-Control-Max-Age": "600"})

    def _phase(self, phase: Phase) -> None:
        self.server.guard.enter(self.connection, phase)

    def _cors_headers(self) -> dict[str, str]:
        """For a request from an allowed page: the headers that let its script read the reply."""
        origin = self.headers.get("Origin") if getattr(self, "headers", None) else None
        if origin is None or not self.access.origin_allowed(origin):
            return {}
        return {"Access-Control-Allow-Origin": origin, "Vary": "Origin"}

    # -- routes -------------------------------------------------------------------------------

    def do_GET(self) -> None:  # noqa: N802 (http.server's name)
        url = urlsplit(self.path)
        routes: dict[str, Callable[[], Message | bytes]] = {"/healthz": self.service.health,
                                                             "/terrain": self.terrain_body}
        if url.path in routes:
            self._answer(f"GET {url.path}", lambda _request_id: routes[url.path]())
        elif url.path == "/metrics":
            self._metrics(parse_qs(url.query).get("format", ["json"])[0])
        elif url.path == "/schema":
            self._send(200, schema_json())
        elif url.path == "/plan":
            self._error(405, "use POST /plan with a JSON plan request")
        else:
            self._error(404, f"no route {url.path[:100]}: use POST /plan, GET /healthz, /metrics, /terrain, /schema")

    def do_POST(self) -> None:  # noqa: N802 (http.server's name)
        route = urlsplit(self.path).path
        posts: dict[str, tuple[int, Callable[[bytes, str], Message | bytes | tuple[bytes, str]]]] = {
            "/plan": (MAX_REQUEST_BYTES, lambda body, request_id: self.service.plan_payload(
                body, request_id, client=f"http:{self.client_address[0]}")),  # server.clients: a peer address
            "/mission": (MAX_MISSION_BYTES, lambda body, _request_id: self.service.mission_payload(body)),
        }
        if route not in posts:
            self.close_connection = True  # its body is not read
            self._error(404, f"no route POST {self.path[:100]}: use POST /plan or POST /mission")
            return
        limit, handler = posts[route]
        try:
            length = int(self.headers.get("Content-Length", "0"))
        except ValueError:
            self.close_connection = True  # where the body ends is unknown: never read it as a request
            self._error(400, "Content-Length must be an integer")
            return
        if length > limit:
            self.close_connection = True  # do not read a body we refuse
            self._error(413, f"payload of {length} bytes exceeds the limit of {limit} bytes")
            return
        try:
            body = self.rfile.read(length) if length > 0 else b""
        except OSError as exc:  # timed out or reset: nobody to answer
            self.close_connection = True
            log.debug("POST %s: body not received: %s", route, exc)
            return
        if len(body) < length:
            self.close_connection = True
            log.debug("POST %s: the client closed after %d of %d bytes", route, len(body), length)
            return
        self._answer(f"POST {route}", lambda request_id: handler(body, request_id))

    def _answer(self, what: str, handler: Callable[[str], Message | bytes | tuple[bytes, str]]) -> None:
        """Reply with ``handler(request_id)`` (a message, its encoded JSON, or a file's bytes and media
        type), or with the error :mod:`server.failures` makes of what it raised."""
        self._phase("working")
        request_id = new_request_id()
        try:
            reply = handler(request_id)
            body, content_type = reply if isinstance(reply, tuple) else (
                reply if isinstance(reply, bytes) else reply.to_json(), "application/json")
        except Exception as exc:  # noqa: BLE001 (a request must never take the server down)
            status, error = failure_reply(exc, request_id, what)
            retry_after = getattr(exc, "retry_after_s", None)  # a busy server says when to come back
            self._send(status, error.to_json(), headers={"Retry-After": str(retry_after)} if retry_after else {})
        else:
            self._send(200, body, content_type)

    def _metrics(self, form: str) -> None:
        import json

        self._phase("working")
        if form == "prometheus":
            self._send(200, self.service.metrics.prometheus().encode(), "text/plain; version=0.0.4")
        elif form == "json":
            self._send(200, json.dumps(self.service.metrics.snapshot()).encode())
        else:
            self._error(400, f"format must be json or prometheus, got {form[:40]!r}")

    def _error(self, status: int, message: str) -> None:
        self._send(status, ErrorReply(message).to_json())

    def send_error(self, code: int, message: str | None = None, explain: str | None = None) -> None:
        """The standard library's replies to malformed HTTP (400, 414, 431, 501, 505), as JSON with a
        status line: a request line it could not read leaves the version at HTTP/0.9, which has none."""
        self.close_connection = True
        if self.request_version == "HTTP/0.9":
            self.request_version = "HTTP/1.0"
        self._error(code, message or HTTPStatus(code).phrase)

    def _send(self, status: int, body: bytes, content_type: str = "application/json",
              headers: dict[str, str] | None = None) -> None:
        self._phase("sending")
        try:
            self.send_response(status, HTTPStatus(status).phrase)
            self.send_header("Content-Type", content_type)
            self.send_header("Content-Length", str(len(body)))
            for name, value in {**self._cors_headers(), **(headers or {})}.items():
                self.send_header(name, value)
            self.end_headers()
            self.wfile.write(body)
        except OSError:
            log.debug("client went away before the reply")  # it costs nothing more

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 (http.server's name)
        log.debug("%s %s", self.address_string(), format % args)
