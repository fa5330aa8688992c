"""The bearer token on zenoh: a query without the attachment ``Bearer <token>`` gets an error reply."""

from __future__ import annotations

import pytest

from server.client import NoeClient, ServerError
from server.messages import GoalPoint, PlanRequest, StartPose
from server.session import ZenohSettings

TOKEN = "zenoh-token-of-some-length"


@pytest.fixture(scope="module")
def guarded_server(service, listening):
    from server.zenoh_transport import ZenohServer

    server, server.endpoint = listening(
        lambda e: ZenohServer(service, ZenohSettings(listen=(e,), prefix="noeguard"), token=TOKEN))
    yield server
    server.close()


def test_without_the_token_every_query_is_refused(guarded_server) -> None:
    with NoeClient(guarded_server.endpoint, prefix="noeguard") as client:
        with pytest.raises(ServerError, match="needs a token: send the attachment 'Bearer <token>'"):
            client.health()
        with pytest.raises(ServerError, match="needs a token"):
            client.terrain()
        with pytest.raises(ServerError, match="needs a token"):
            client.plan(PlanRequest("ours", StartPose(20, 20), GoalPoint(90, 90), mode="single"))
        assert client.servers() == []  # the pool's health of every server is refused too
    with NoeClient(guarded_server.endpoint, prefix="noeguard", token="another-token-entirely") as client:
        with pytest.raises(ServerError, match="wrong token"):
            client.health()


def test_with_the_token_it_is_served(guarded_server) -> None:
    with NoeClient(guarded_server.endpoint, prefix="noeguard", token=TOKEN) as client:
        assert client.health().planners
        assert len(client.servers()) == 1
        reply = client.plan(PlanRequest("ours", StartPose(20, 20), GoalPoint(90, 90), mode="single"))
        assert reply.planner == "ours"
