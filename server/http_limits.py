"""How long and how many: the HTTP server's connection cap and whole-request deadlines.

The standard library's server gives every connection a thread and a timeout per ``recv``, so a
client that sends one byte every 25 s holds its thread for ever, and a few hundred such clients
hold as many threads. :class:`ConnectionGuard` bounds both:

- every connection is in one phase: *receiving* a request (its line, headers and body, or waiting
  for the next one on a kept-alive connection), *working* (the service computes the reply: the
  service's own budgets bound that) or *sending* the reply. Receiving and sending each have a
  whole-phase deadline (:attr:`HttpLimits.request_deadline_s`, :attr:`HttpLimits.reply_deadline_s`),
  however the bytes trickle; a connection past it is shut down, which wakes its thread at once;
- at most :attr:`HttpLimits.max_connections` connections are open. A new one past the cap takes
  the place of the connection that has been receiving the longest (at least
  :attr:`HttpLimits.evictable_after_s`: an idle kept-alive connection, or a slow client), so slow
  clients cannot lock out a client that sends its request at once; when every connection is
  working or sending, the new one gets a 503 with ``Retry-After`` and no thread.
"""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass
from typing import Literal

from terrains.errors import NoeError

Phase = Literal["receiving", "working", "sending"]

REAP_EVERY_S = 0.25
"""How often connections are checked against their deadlines: a deadline is kept within this."""


@dataclass(frozen=True)
class HttpLimits:
    """The HTTP server's bounds on connections and on how long a client may take."""

    max_connections: int = 256
    """Connections open at once (one thread each); past it a slow one is closed or the new one refused."""
    request_deadline_s: float = 30.0
    """Whole time to receive a request (line, headers, body), or to wait idle for the next one."""
    reply_deadline_s: float = 60.0
    """Whole time to send a reply to a client that reads it slowly."""
    evictable_after_s: float = 1.0
    """A connection receiving for at least this long may be closed to admit a new one."""
    retry_after_s: int = 1
    """The ``Retry-After`` of the 503 that a connection past the cap gets."""

    def __post_init__(self) -> None:
        if not isinstance(self.max_connections, int) or self.max_connections < 1:
            raise NoeError(f"max_connections must be a positive integer, got {self.max_connections!r}")
        for name in ("request_deadline_s", "reply_deadline_s", "evictable_after_s"):
            value = getattr(self, name)
            if not 0 < value < float("inf"):
                raise NoeError(f"{name} must be a positive number of seconds, got {value!r}")
        if not isinstance(self.retry_after_s, int) or self.retry_after_s < 1:
            raise NoeError(f"retry_after_s must be a positive integer, got {self.retry_after_s!r}")


class _Connection:
    __slots__ = ("phase", "since", "deadline", "cut")

    def __init__(self, phase: Phase, since: float, deadline: float) -> None:
        self.phase, self.since, self.deadline, self.cut = phase, since, deadline, False


class ConnectionGuard:
    """The open connections, their phases and deadlines; a reaper thread shuts down those past them."""

    def __init__(self, limits: HttpLimits) -> None:
        self.limits = limits
        self._lock = threading.Lock()
        self._open: dict[socket.socket, _Connection] = {}
        self._stop = threading.Event()
        self._reaper = threading.Thread(target=self._reap, name="noe-http-deadlines", daemon=True)
        self._reaper.start()

    def admit(self, sock: socket.socket) -> bool:
        """Take ``sock`` in (receiving), making room by closing the longest-receiving connection if
        the cap is reached; False when there is none to close (then the caller refuses ``sock``)."""
        now = time.monotonic()
        with self._lock:
            if len(self._open) >= self.limits.max_connections:
                oldest = min(((s, c) for s, c in self._open.items() if c.phase == "receiving" and not c.cut
                              and now - c.since >= self.limits.evictable_after_s),
                             key=lambda item: item[1].since, default=None)
                if oldest is None:
                    return False
                self._cut(*oldest)
                del self._open[oldest[0]]
            self._open[sock] = _Connection("receiving", now, now + self.limits.request_deadline_s)
        return True

    def enter(self, sock: socket.socket, phase: Phase) -> None:
        """``sock`` starts ``phase``; receiving and sending get their deadline from now."""
        now = time.monotonic()
        deadline = {"receiving": self.limits.request_deadline_s, "sending": self.limits.reply_deadline_s,
                    "working": float("inf")}[phase]
        with self._lock:
            connection = self._open.get(sock)
            if connection is not None and not connection.cut:
                connection.phase, connection.since, connection.deadline = phase, now, now + deadline

    def was_cut(self, sock: socket.socket) -> bool:
        """Whether ``sock`` was shut down for its deadline or to make room (or is not admitted)."""
        with self._lock:
            connection = self._open.get(sock)
            return connection is None or connection.cut

    def release(self, sock: socket.socket) -> None:
        """``sock`` is done with (before it is closed: a closed socket is never shut down here)."""
        with self._lock:
            self._open.pop(sock, None)

    @property
    def open_connections(self) -> int:
        with self._lock:
            return len(self._open)

    def cut(self, *phases: Phase) -> None:
        """Shut down every open connection in one of ``phases`` (on close: those receiving at once,
        the rest after their grace to reply)."""
        with self._lock:
            for sock, connection in self._open.items():
                if connection.phase in phases:
                    self._cut(sock, connection)

    def close(self) -> None:
        self._stop.set()
        self._reaper.join()

    def _reap(self) -> None:
        while not self._stop.wait(REAP_EVERY_S):
            now = time.monotonic()
            with self._lock:
                for sock, connection in self._open.items():
                    if not connection.cut and connection.deadline <= now:
                        self._cut(sock, connection)

    @staticmethod
    def _cut(sock: socket.socket, connection: _Connection) -> None:
        """Wake the connection's thread: a blocked ``recv`` returns empty, a blocked send fails."""
        connection.cut = True
        try:
            sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass  # already gone


def refuse_busy(sock: socket.socket, retry_after_s: int, body: bytes) -> None:
    """Answer a connection past the cap with a 503 without a thread: what the client sent so far is
    read without waiting (so that closing does not reset the connection before it reads the reply)."""
    head = (f"HTTP/1.1 503 Service Unavailable\r\nContent-Type: application/json\r\n"
            f"Content-Length: {len(body)}\r\nRetry-After: {retry_after_s}\r\nConnection: close\r\n\r\n")
    try:
        sock.setblocking(False)
        try:
            sock.recv(65536)
        except BlockingIOError:
            pass
        sock.send(head.encode() + body)
        sock.shutdown(socket.SHUT_WR)
    except OSError:
        pass  # the client is gone: nothing to answer
