"""Slow and greedy HTTP clients with real sockets: whole-request deadlines and the connection cap."""

from __future__ import annotations

import select
import socket
import threading
import time
import urllib.request

import pytest

from server.http_limits import HttpLimits
from server.http_transport import REPLY_GRACE_S, HttpServer
from server.messages import Health
from terrains.errors import NoeError


def _serve(service, **limits: object) -> HttpServer:
    return HttpServer(service, "127.0.0.1", 0, limits=HttpLimits(**limits))  # type: ignore[arg-type]


def _closed_by_server(sock: socket.socket) -> bool:
    """Whether the server has closed ``sock`` (end of stream or a reset), without waiting."""
    if not select.select([sock], [], [], 0)[0]:
        return False
    try:
        return sock.recv(65536) == b""
    except OSError:
        return True


def _health(url: str) -> Health:
    with urllib.request.urlopen(f"{url}/healthz", timeout=10) as response:
        assert response.status == 200
        return Health.from_json(response.read())


class Slowloris:
    """``count`` connections, each sending its request head one byte at a time and never finishing;
    one the server closes is opened again (as an attacker would), and its lifetime recorded."""

    def __init__(self, port: int, count: int, head: bytes = b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n") -> None:
        self.port, self.head = port, head
        self.lifetimes: list[float] = []
        self.refused = 0
        self._sockets = [self._open() for _ in range(count)]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._trickle, daemon=True)
        self._thread.start()

    def _open(self) -> tuple[socket.socket, float, int]:
        sock = socket.create_connection(("127.0.0.1", self.port))
        return sock, time.monotonic(), 0

    def _trickle(self) -> None:
        while not self._stop.wait(0.05):
            for i, (sock, opened, sent) in enumerate(self._sockets):
                if _closed_by_server(sock):
                    self.lifetimes.append(time.monotonic() - opened)
                    sock.close()
                    self._sockets[i] = self._open()
                    continue
                byte = self.head[sent:sent + 1] or b"X"
                try:
                    sock.send(byte)
                except OSError:
                    continue  # closed under us: seen on the next round
                self._sockets[i] = (sock, opened, sent + 1)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        for sock, _opened, _sent in self._sockets:
            sock.close()


def test_slowloris_is_cut_at_the_whole_request_deadline_and_the_honest_client_is_served(service) -> None:
    http = _serve(service, request_deadline_s=1.5)
    attack = Slowloris(http.port, 200)
    try:
        served = []
        for _ in range(6):
            time.sleep(0.5)
            served.append(_health(http.url))
        time.sleep(1.0)
        assert len(served) == 6 and all(h.planners for h in served)
        # each byte arrives well within any per-read timeout: only a whole-request deadline ends them
        assert len(attack.lifetimes) >= 200, "slow connections were left open"
    finally:
        attack.close()
        http.close()


def test_a_body_that_trickles_in_is_cut_at_the_deadline(service) -> None:
    http = _serve(service, request_deadline_s=1.0)
    try:
        sock = socket.create_connection(("127.0.0.1", http.port))
        sock.sendall(b"POST /plan HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 100\r\n\r\n")
        start = time.monotonic()
        while not _closed_by_server(sock):
            assert time.monotonic() - start < 6.0, "the trickling body was never cut"
            sock.send(b" ")
            time.sleep(0.1)
        sock.close()
    finally:
        http.close()


def test_past_the_cap_the_longest_receiving_connection_makes_room_for_an_honest_client(service) -> None:
    http = _serve(service, max_connections=8, evictable_after_s=0.3)
    idle = [socket.create_connection(("127.0.0.1", http.port)) for _ in range(8)]
    try:
        time.sleep(0.6)
        assert _health(http.url).planners
        time.sleep(0.3)
        assert sum(_closed_by_server(sock) for sock in idle) >= 1
        assert http.open_connections <= 8
    finally:
        for sock in idle:
            sock.close()
        http.close()


def test_past_the_cap_with_no_slow_connection_a_new_one_gets_503_with_retry_after(service) -> None:
    http = _serve(service, max_connections=2, evictable_after_s=60.0, retry_after_s=3)
    held = [socket.create_connection(("127.0.0.1", http.port)) for _ in range(2)]
    try:
        time.sleep(0.3)
        with socket.create_connection(("127.0.0.1", http.port), timeout=10) as extra:
            reply = b""
            while chunk := extra.recv(65536):
                reply += chunk
        head, _, body = reply.partition(b"\r\n\r\n")
        assert head.startswith(b"HTTP/1.1 503 ")
        assert b"\r\nRetry-After: 3\r\n" in head
        assert b"too many connections" in body
    finally:
        for sock in held:
            sock.close()
        http.close()


def test_close_ends_slow_connections_too(service) -> None:
    http = _serve(service)
    slow = [socket.create_connection(("127.0.0.1", http.port)) for _ in range(5)]
    for sock in slow:
        sock.sendall(b"GET /healthz HTTP/1.1\r\n")
    time.sleep(0.2)
    start = time.monotonic()
    http.close()
    assert time.monotonic() - start < REPLY_GRACE_S  # no grace for connections without a request in hand
    assert all(_closed_by_server(sock) or sock.recv(1) == b"" for sock in slow)
    for sock in slow:
        sock.close()


@pytest.mark.parametrize(("field", "value"), [("max_connections", 0), ("request_deadline_s", 0.0),
                                              ("reply_deadline_s", float("inf")), ("retry_after_s", 0)])
def test_limits_refuse_nonsense_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(NoeError, match=field):
        HttpLimits(**{field: value})  # type: ignore[arg-type]
