"""Who may ask over HTTP: the bearer token, Origin (a web page posting to the API) and Host (DNS rebinding)."""

from __future__ import annotations

import http.client
import json
from pathlib import Path

import pytest

from server.access import HttpAccess, read_token
from server.messages import ErrorReply, Health
from terrains.errors import NoeError

TOKEN = "s3cret-token-of-some-length"
PLAN = b'{"planner": "ours", "start": {"x": 20, "y": 20}, "goal": {"x": 90, "y": 90}, "mode": "single"}'


@pytest.fixture(scope="module")
def open_http(service):
    from server.http_transport import HttpServer

    server = HttpServer(service, "127.0.0.1", 0)
    yield server
    server.close()


@pytest.fixture(scope="module")
def token_http(service):
    from server.http_transport import HttpServer

    server = HttpServer(service, "127.0.0.1", 0, access=HttpAccess(
        TOKEN, allow_origins=("https://app.example.org",), allow_hosts=("noe.example.org",)))
    yield server
    server.close()


def _call(server, method: str, path: str, body: bytes | None = None,
          headers: dict[str, str] | None = None) -> tuple[int, bytes, http.client.HTTPResponse]:
    connection = http.client.HTTPConnection("127.0.0.1", server.port, timeout=30)
    try:
        connection.request(method, path, body=body, headers=headers or {})
        response = connection.getresponse()
        return response.status, response.read(), response
    finally:
        connection.close()


def _plans(server) -> int:
    return json.loads(_call(server, "GET", "/metrics")[1]).get("ours", {}).get("requests", 0)


def test_a_web_page_posting_text_plain_is_refused_before_any_planning(open_http) -> None:
    before = _plans(open_http)
    status, body, _ = _call(open_http, "POST", "/plan", PLAN, {"Origin": "http://evil.example",
                                                                "Content-Type": "text/plain"})
    assert status == 403 and "cross-origin request from 'http://evil.example' refused" in ErrorReply.from_json(body).error
    status, _, _ = _call(open_http, "GET", "/terrain", headers={"Origin": "null"})
    assert status == 403
    assert _plans(open_http) == before
    assert _call(open_http, "POST", "/plan", PLAN)[0] == 200  # no Origin: not a page, served


@pytest.mark.parametrize(("host", "status"), [
    ("127.0.0.1:8765", 200), ("localhost:8765", 200), ("[::1]:8765", 200), ("10.1.2.3", 200), ("server:8765", 200),
    ("attacker.example:8765", 403), ("127.0.0.1.nip.io", 403), ("", 403)])
def test_a_host_header_that_names_another_site_is_refused(open_http, host: str, status: int) -> None:
    got, body, _ = _call(open_http, "GET", "/healthz", headers={"Host": host})
    assert got == status, body
    if status == 403:
        assert "is not this server's" in ErrorReply.from_json(body).error


def test_with_a_token_every_route_needs_it(token_http) -> None:
    for method, path, body in (("GET", "/healthz", None), ("GET", "/terrain", None), ("GET", "/metrics", None),
                               ("POST", "/plan", PLAN), ("GET", "/nowhere", None)):
        status, raw, response = _call(token_http, method, path, body)
        assert status == 401, path
        assert response.headers["WWW-Authenticate"] == 'Bearer realm="noe"'
        assert "Authorization: Bearer <token>" in ErrorReply.from_json(raw).error
        status, raw, _ = _call(token_http, method, path, body, {"Authorization": "Bearer wrong-token-xxxxxxxxxx"})
        assert status == 401 and ErrorReply.from_json(raw).error == "wrong token"
    status, raw, _ = _call(token_http, "GET", "/healthz", headers={"Authorization": f"Bearer {TOKEN}"})
    assert status == 200 and Health.from_json(raw).planners
    assert _call(token_http, "POST", "/plan", PLAN, {"Authorization": f"Bearer {TOKEN}"})[0] == 200


def test_an_allowed_origin_and_host_are_served_with_cors_headers(token_http) -> None:
    auth = {"Authorization": f"Bearer {TOKEN}"}
    status, _, response = _call(token_http, "GET", "/healthz",
                                headers={**auth, "Origin": "https://app.example.org", "Host": "noe.example.org"})
    assert status == 200 and response.headers["Access-Control-Allow-Origin"] == "https://app.example.org"
    status, _, response = _call(token_http, "OPTIONS", "/plan", headers={"Origin": "https://app.example.org"})
    assert status == 204  # a browser's preflight carries no token: it sends it with the request itself
    assert "Authorization" in response.headers["Access-Control-Allow-Headers"]
    assert response.headers["Access-Control-Allow-Origin"] == "https://app.example.org"
    assert _call(token_http, "OPTIONS", "/plan")[0] == 401
    status, _, _ = _call(token_http, "GET", "/healthz", headers={**auth, "Origin": "https://other.example.org"})
    assert status == 403


def test_read_token(tmp_path: Path) -> None:
    path = tmp_path / "token"
    path.write_text(f"  {TOKEN}\n")
    assert read_token(path) == TOKEN
    for text in ("short", "two words in a long enough token", ""):
        path.write_text(text)
        with pytest.raises(NoeError, match="at least 16 printable"):
            read_token(path)
    with pytest.raises(NoeError, match="cannot read it"):
        read_token(tmp_path / "missing")


def test_access_refuses_nonsense() -> None:
    with pytest.raises(NoeError, match="allowed origin must look like"):
        HttpAccess(allow_origins=("app.example.org",))
    with pytest.raises(NoeError, match="token must be at least"):
        HttpAccess(token="x")
