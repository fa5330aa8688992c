"""The per-client query rate: the bucket's arithmetic on an injected clock, then real zenoh and HTTP
clients over the rate answered busy while another client is served."""

from __future__ import annotations

import threading
import time
import urllib.error
import urllib.request

import pytest

from server.client import NoeClient, ServerError
from server.clients import QueryRate
from server.session import ServiceOptions, ZenohSettings
from terrains.errors import NoeError


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_a_burst_then_the_steady_rate_per_client() -> None:
    clock = Clock()
    rate = QueryRate(4.0, burst=4, clock=clock)  # quarters of a second: exact in binary
    assert [rate.allow("a") for _ in range(5)] == [True] * 4 + [False]
    assert rate.allow("b")  # another client has a bucket of its own
    clock.now += 0.25  # one query's worth refilled
    assert rate.allow("a") and not rate.allow("a")
    clock.now += 0.125  # half a query's worth: not yet
    assert not rate.allow("a")
    clock.now += 0.125
    assert rate.allow("a")
    clock.now += 60.0  # a long quiet fills the bucket, never above its burst
    assert [rate.allow("a") for _ in range(5)] == [True] * 4 + [False]


def test_the_default_burst_is_two_seconds_of_the_rate() -> None:
    assert QueryRate(200.0).burst == 400.0


def test_quiet_clients_buckets_are_forgotten_and_nothing_it_decides_changes() -> None:
    clock = Clock()
    rate = QueryRate(10.0, burst=4, clock=clock)
    for client in range(1000):
        rate.allow(f"zenoh:{client}")
    assert rate.tracked() == 1000
    clock.now += rate.refill_s + 0.01  # every bucket full again
    assert rate.allow("fresh")
    assert rate.tracked() == 1
    assert [rate.allow("zenoh:3") for _ in range(5)] == [True] * 4 + [False]


@pytest.mark.parametrize("per_s, burst", [(0.0, None), (-1.0, None), (10.0, 0.5)])
def test_a_rate_or_burst_that_lets_nothing_through_is_refused(per_s: float, burst: float | None) -> None:
    with pytest.raises(ValueError, match="must be"):
        QueryRate(per_s, burst)


@pytest.mark.parametrize("value", [0, 0.5, -3, True, "fast"])
def test_the_option_must_let_a_query_a_second_through(value: object) -> None:
    with pytest.raises(NoeError, match="queries_per_client_s must be at least 1"):
        ServiceOptions(queries_per_client_s=value)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def slow_service(small_terrain):
    """A service without policies that lets each client one query a second, a burst of two."""
    from server.service import PlanningService

    with PlanningService(small_terrain, options=ServiceOptions(queries_per_client_s=1)) as svc:
        yield svc


def _refusals(ask, count: int = 10) -> tuple[list[str], float]:
    """Ask ``count`` times back to back: the refusals' messages, and the seconds it took."""
    started, refused = time.monotonic(), []
    for _ in range(count):
        try:
            ask()
        except (ServerError, urllib.error.HTTPError) as exc:
            refused.append(exc.read().decode() if isinstance(exc, urllib.error.HTTPError) else str(exc))
            if isinstance(exc, urllib.error.HTTPError):
                assert exc.code == 503 and exc.headers["Retry-After"]
    return refused, time.monotonic() - started


def test_a_zenoh_client_over_its_rate_is_busy_and_another_is_served(slow_service, listening) -> None:
    from server.zenoh_transport import ZenohServer

    server, endpoint = listening(lambda e: ZenohServer(slow_service, ZenohSettings(listen=(e,), prefix="noerate")))
    try:
        with NoeClient(endpoint, prefix="noerate") as greedy, NoeClient(endpoint, prefix="noerate") as other:
            refused, took_s = _refusals(greedy.health)
            assert len(refused) >= 10 - (2 + took_s + 1), (refused, took_s)  # a burst of 2, then 1 a second
            assert refused and all("busy" in r and "queries a second" in r for r in refused), refused
            assert other.health().planners == ["expert"]
    finally:
        server.close()


def test_an_http_host_over_its_rate_gets_503_with_retry_after(slow_service) -> None:
    from server.http_transport import HttpServer

    server = HttpServer(slow_service, "127.0.0.1", 0)
    try:
        def ask() -> None:
            with urllib.request.urlopen(f"{server.url}/healthz", timeout=10) as response:
                assert response.status == 200

        refused, took_s = _refusals(ask)
        assert len(refused) >= 10 - (2 + took_s + 1), (refused, took_s)
        assert refused and all("busy" in r and "queries a second" in r for r in refused), refused
    finally:
        server.close()


def test_held_queries_are_answered_in_order_and_at_most_so_many_are_held() -> None:
    from server.zenoh_transport import HeldQueries

    answered: list[tuple[str, str]] = []
    done = threading.Event()

    def answer(query: str, reason: str) -> None:
        answered.append((query, reason))
        if len(answered) == 2:
            done.set()

    held = HeldQueries(3600.0, 2, answer)  # held until close
    assert held.hold("q1", "over") and held.hold("q2", "over")
    assert not held.hold("q3", "over")  # full: the caller drops it
    assert answered == []
    held.close()
    assert done.wait(5) and answered == [("q1", "over"), ("q2", "over")]
    assert not held.hold("q4", "over")  # closed


def test_a_held_query_is_answered_once_its_delay_is_over() -> None:
    from server.zenoh_transport import HeldQueries

    done = threading.Event()
    held = HeldQueries(0.0, 8, lambda _query, _reason: done.set())
    try:
        assert held.hold("q", "over")
        assert done.wait(5)
    finally:
        held.close()


def test_the_rate_from_toml_then_the_flag(tmp_path) -> None:
    from server.session import load_settings

    config = tmp_path / "noe.toml"
    config.write_text("[planners]\nqueries_per_client_s = 400\n")
    assert load_settings(config).queries_per_client_s == 400
    assert load_settings(config, queries_per_client_s=5.0).queries_per_client_s == 5.0
    assert load_settings(None).queries_per_client_s == 50.0
