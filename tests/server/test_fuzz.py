"""A small fuzz of both transports (the cases of ``tests/bench/fuzz_server.py``, a few hundred):
every malformed request gets a 4xx error reply, every valid one a plan, nothing is lost, nothing
is an internal error, nothing writes a traceback, and the server is healthy afterwards."""

from __future__ import annotations

import logging

import pytest

from models.config import PRESETS
from server.messages import Health
from terrains import ElevationMap


@pytest.fixture(scope="module")
def fuzz(bench_module):
    return bench_module("fuzz_server")


@pytest.fixture(scope="module")
def terrain(fuzz, small_terrain: ElevationMap):
    return fuzz.terrain_of(small_terrain, PRESETS["lite"].expert.max_clearance_m)


@pytest.fixture(scope="module")
def http(service):
    from server.http_transport import HttpServer

    server = HttpServer(service, "127.0.0.1", 0)
    yield server
    server.close()


def _check(fuzz, results, caplog, capfd) -> None:
    rows = fuzz.summary(results)
    bad = {kind: row for kind, row in rows.items() if row["wrong"] or row["internal"] or row["lost"]}
    examples = [(c.kind, c.payload[:80] if c.payload else c.raw_http and c.raw_http[:80], o)
                for c, o in results if fuzz.classify(c, o) in ("wrong", "internal", "lost")][:5]
    assert not bad, f"{bad}; e.g. {examples}"
    assert len({c.kind for c, _ in results}) >= 15  # every family was sent, and valid plans
    errors = [r for r in caplog.records if r.levelno >= logging.ERROR or r.exc_info]
    assert not errors, [r.getMessage() for r in errors[:5]]
    assert "Traceback" not in capfd.readouterr().err


def test_fuzz_over_zenoh(fuzz, terrain, zenoh_server, caplog, capfd) -> None:
    from server.session import ZenohSettings

    caplog.set_level(logging.DEBUG)
    cases = fuzz.cases(300, terrain, seed=7, fly_share=0.05)
    session = ZenohSettings(mode="client", listen=(), connect=(zenoh_server.endpoint,)).open()
    try:
        results = fuzz.run_cases(lambda _i, case: fuzz.zenoh_send(session, "noetest", case), cases, clients=4)
        _check(fuzz, results, caplog, capfd)
        replies = list(session.get("noetest/health", timeout=10.0))
        assert Health.from_json(replies[0].ok.payload.to_bytes()).planners == ["expert", "bc", "ours"]
    finally:
        session.close()


def test_fuzz_over_http(fuzz, terrain, http, caplog, capfd) -> None:
    caplog.set_level(logging.DEBUG)
    cases = fuzz.cases(200, terrain, seed=8, http=True)
    results = fuzz.run_cases(lambda _i, case: fuzz.http_send(http.host, http.port, case), cases, clients=4)
    _check(fuzz, results, caplog, capfd)
    assert {c.kind for c, _ in results} >= {"broken HTTP: request line", "broken HTTP: short body", "valid plan"}
    health = fuzz.Case("health", "plan", None, True, raw_http=b"GET /healthz HTTP/1.1\r\nConnection: close\r\n\r\n")
    assert fuzz.http_send(http.host, http.port, health).status == 200
