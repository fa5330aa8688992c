"""The console page's token: with ``noe console --token-file FILE``, the page shows nothing until
the browser has presented the token.

    http://127.0.0.1:8080/              a small form asks for the token
    http://127.0.0.1:8080/?token=TOKEN  opens the page at once (a link to share with whoever may see it)

The right token, from the form or the address, gets a cookie (``HttpOnly``, ``SameSite=Strict``,
named per port, holding a keyed hash of the token rather than the token) and a redirect to the page without the token in its address; the page itself and
its websocket (every scene and GUI message) need that cookie, anything else gets a 401. viser has
no hook for this: while its server starts, the ``process_request`` it hands to
``websockets.asyncio.server.serve`` is wrapped with this check (:func:`open_page`).
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import html
import http
import sys
import threading
from collections.abc import Callable
from http.cookies import CookieError, SimpleCookie
from typing import Any
from urllib.parse import parse_qs, urlsplit

import viser
import websockets.asyncio.server
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

ProcessRequest = Callable[[Any, Request], Response | None]

_STARTING = threading.Lock()
"""One page starts at a time while ``websockets.asyncio.server.serve`` is wrapped."""

PROMPT = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>noe console</title>
<style>body{{font:16px system-ui,sans-serif;margin:20vh auto;max-width:24em}}input{{width:100%;font:inherit}}</style>
</head><body><h1>noe console</h1><p>{message}</p>
<form method="get" action="/"><input name="token" type="password" autofocus autocomplete="current-password"
 aria-label="token"><p><button type="submit">Open</button></p></form></body></html>
"""


def open_page(host: str, port: int, token: str | None, **options: Any) -> viser.ViserServer:
    """A ``viser.ViserServer`` on ``host:port`` (``options`` go to it) that asks for ``token`` first
    (none asked when ``token`` is None)."""
    if token is None:
        return _viser(host, port, options)
    with _STARTING:
        serve = websockets.asyncio.server.serve

        def guarded_serve(handler: Any, *args: Any, process_request: ProcessRequest | None = None,
                          **kwargs: Any) -> Any:
            return serve(handler, *args, process_request=_guard(token, cookie_name(port), process_request), **kwargs)

        websockets.asyncio.server.serve = guarded_serve  # type: ignore[misc,assignment]
        try:
            return _viser(host, port, options)
        finally:
            websockets.asyncio.server.serve = serve  # type: ignore[misc]


def cookie_name(port: int) -> str:
    """Cookies are per host, not per port: two consoles on one machine keep theirs apart."""
    return f"noe_token_{port}"


def _viser(host: str, port: int, options: dict[str, Any]) -> viser.ViserServer:
    with contextlib.redirect_stdout(sys.stderr):  # viser prints a banner; stdout carries only our URL
        return viser.ViserServer(host=host, port=port, **options)


def _guard(token: str, cookie: str, inner: ProcessRequest | None) -> ProcessRequest:
    """viser's ``process_request``, behind the token."""

    ticket = hmac.new(token.encode(), b"noe console page", hashlib.sha256).hexdigest()

    def process_request(connection: Any, request: Request) -> Response | None:
        if _same(_cookie(request, cookie), ticket):
            return inner(connection, request) if inner is not None else None
        presented = parse_qs(urlsplit(request.path).query).get("token", [None])[0]
        if _same(presented, token):
            return _response(http.HTTPStatus.SEE_OTHER, {
                "Location": urlsplit(request.path).path or "/",
                "Set-Cookie": f"{cookie}={ticket}; HttpOnly; SameSite=Strict; Path=/"})
        if request.headers.get("Upgrade", "").lower() == "websocket":
            return _response(http.HTTPStatus.UNAUTHORIZED, {"Content-Type": "text/plain"}, b"token needed\n")
        message = "Wrong token: try again." if presented is not None else "This console needs its token."
        return _response(http.HTTPStatus.UNAUTHORIZED, {"Content-Type": "text/html; charset=utf-8"},
                         PROMPT.format(message=html.escape(message)).encode())

    return process_request


def _same(presented: str | None, secret: str) -> bool:
    return presented is not None and hmac.compare_digest(presented.encode(errors="replace"), secret.encode())


def _cookie(request: Request, name: str) -> str | None:
    try:
        morsel = SimpleCookie(request.headers.get("Cookie", "")).get(name)
    except CookieError:
        return None
    return morsel.value if morsel is not None else None


def _response(status: http.HTTPStatus, headers: dict[str, str], body: bytes = b"") -> Response:
    return Response(status.value, status.phrase, Headers({**headers, "Content-Length": str(len(body)),
                                                          "Cache-Control": "no-store"}), body)
