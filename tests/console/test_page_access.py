"""The console page behind its token, on a real viser server: a form first, the page and its
websocket only with the cookie that the right token earns."""

from __future__ import annotations

import http.client

import pytest
import viser
import websockets.exceptions
import websockets.sync.client

from console.page_access import cookie_name, open_page

TOKEN = "console-token-of-some-length"


@pytest.fixture(scope="module")
def page(free_port):
    server = open_page("127.0.0.1", free_port(), TOKEN, verbose=False)
    yield server
    server.stop()


def _get(port: int, path: str, headers: dict[str, str] | None = None) -> http.client.HTTPResponse:
    connection = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    connection.request("GET", path, headers=headers or {})
    response = connection.getresponse()
    response.body = response.read()  # type: ignore[attr-defined]
    connection.close()
    return response


def _websocket(port: int, headers: dict[str, str] | None = None):
    return websockets.sync.client.connect(f"ws://127.0.0.1:{port}", additional_headers=headers,
                                          subprotocols=[f"viser-v{viser.__version__}"], open_timeout=30)


def test_without_the_token_the_page_is_a_form_and_the_websocket_is_refused(page) -> None:
    port = page.get_port()
    first = _get(port, "/")
    assert first.status == 401 and b"<form" in first.body and b"needs its token" in first.body
    assert b"Viser" not in first.body
    wrong = _get(port, "/?token=not-the-token-at-all")
    assert wrong.status == 401 and b"Wrong token" in wrong.body and "Set-Cookie" not in wrong.headers
    with pytest.raises(websockets.exceptions.InvalidStatus, match="401"):
        _websocket(port)
    with pytest.raises(websockets.exceptions.InvalidStatus, match="401"):
        _websocket(port, {"Cookie": f"{cookie_name(port)}={TOKEN}"})  # the token is not the cookie


def test_the_token_earns_a_cookie_that_opens_the_page_and_its_websocket(page) -> None:
    port = page.get_port()
    granted = _get(port, f"/?token={TOKEN}")
    assert granted.status == 303 and granted.headers["Location"] == "/"
    cookie = granted.headers["Set-Cookie"]
    assert cookie.startswith(f"{cookie_name(port)}=") and "HttpOnly" in cookie and "SameSite=Strict" in cookie
    assert TOKEN not in cookie
    jar = {"Cookie": cookie.split(";")[0]}
    opened = _get(port, "/", jar)
    assert opened.status == 200 and b"Viser client" in opened.body
    with _websocket(port, jar) as socket:
        assert socket.recv(timeout=30)  # viser's first messages: the page's state


def test_without_a_token_nothing_is_asked(free_port) -> None:
    server = open_page("127.0.0.1", free_port(), None, verbose=False)
    try:
        assert _get(server.get_port(), "/").status == 200
    finally:
        server.stop()


@pytest.mark.browser
def test_in_the_browser_the_form_asks_and_the_right_token_opens_the_page(page, browser) -> None:
    tab = browser.new_page()
    try:
        tab.goto(f"http://127.0.0.1:{page.get_port()}/", timeout=60_000)
        assert tab.locator("canvas").count() == 0
        tab.fill("input[name=token]", "a wrong guess of a token")
        tab.click("button")
        tab.wait_for_selector("text=Wrong token", timeout=30_000)
        tab.fill("input[name=token]", TOKEN)
        tab.click("button")
        tab.wait_for_selector("canvas", timeout=60_000)
        assert "token" not in tab.url
    finally:
        tab.close()
