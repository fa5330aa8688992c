"""The JSON Schema made from the wire types: valid, the one that docs/server.md's examples follow,
in step with the decoder, and served by ``noe schema``, ``GET /schema`` and ``<prefix>/schema``."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import urllib.request
from pathlib import Path

import jsonschema
import pytest

from server.messages import API_VERSION, PUBLICATIONS, REPLIES, REQUESTS, Message, MessageError, schema_json
from server.session import ServiceOptions

ROOT = Path(__file__).resolve().parents[2]
MESSAGES: dict[str, type[Message]] = {cls.__name__: cls for cls in REQUESTS + REPLIES + PUBLICATIONS}
EXAMPLE = re.compile(r"^```json(?P<name>[^\n]*)\n(?P<body>.*?)^```", re.S | re.M)


def _schema() -> dict:
    return json.loads(schema_json())


def _validator(name: str) -> jsonschema.Draft202012Validator:
    return jsonschema.Draft202012Validator({"$ref": f"#/$defs/{name}", "$defs": _schema()["$defs"]})


def _doc_examples() -> list[tuple[str, str]]:
    return [(m["name"].strip(), m["body"]) for m in EXAMPLE.finditer((ROOT / "docs" / "server.md").read_text())]


def test_the_schema_is_valid_and_covers_every_message() -> None:
    schema = _schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    assert schema["api_version"] == API_VERSION
    assert set(schema["requests"]) == {c.__name__ for c in REQUESTS}
    assert set(schema["replies"]) == {c.__name__ for c in REPLIES}
    assert set(schema["publications"]) == {c.__name__ for c in PUBLICATIONS}
    plan = schema["$defs"]["PlanRequest"]
    assert plan["additionalProperties"] is False and plan["required"] == ["planner", "start", "goal"]
    assert plan["properties"]["seed"]["maximum"] == 2**31 - 1
    assert plan["properties"]["planner"]["description"] == "Which planner answers."  # the field's docstring
    assert "additionalProperties" not in schema["$defs"]["PlanReply"]  # a newer server's fields are read


@pytest.mark.parametrize(("name", "body"), _doc_examples(), ids=lambda v: v if isinstance(v, str) and len(v) < 20 else "")
def test_every_example_in_docs_server_md_follows_the_schema(name: str, body: str) -> None:
    """Each ```json block names its message (```json PlanRequest); requests validate against the
    request schemas, replies against the reply schemas, and the decoder reads each one."""
    assert name in MESSAGES, f"a JSON example in docs/server.md names no message: {name!r}"
    _validator(name).validate(json.loads(body))
    MESSAGES[name].from_json(body)


def test_the_docs_show_every_request_and_reply() -> None:
    names = {name for name, _ in _doc_examples()}
    assert {c.__name__ for c in REQUESTS} <= names
    assert {"PlanReply", "Health", "ErrorReply", "FlightStarted"} <= names


@pytest.mark.parametrize("change", [
    {"planner": "rrt"}, {"seed": -1}, {"seed": 1.5}, {"timeout_s": 0}, {"timeout_s": 601}, {"speed": 2},
    {"start": {"x": 1e11, "y": 2}}, {"start": {"lat": 95, "lon": 2}}, {"observers": [{"x": 1, "y": 2}] * 17},
    {"request_id": "a/b"}, {"request_id": "x" * 65}, {"guard": "maps"}, {"mode": None, "include_images": "yes"},
])
def test_the_schema_refuses_what_the_decoder_refuses(change: dict) -> None:
    good = {"planner": "bc", "start": {"x": 1, "y": 2}, "goal": {"x": 3, "y": 4}, "seed": 3, "request_id": "a-1"}
    _validator("PlanRequest").validate(good)
    MESSAGES["PlanRequest"].from_json(json.dumps(good))
    bad = {**good, **change}
    assert not _validator("PlanRequest").is_valid(bad)
    with pytest.raises(MessageError):
        MESSAGES["PlanRequest"].from_json(json.dumps(bad))


def test_noe_schema_prints_it() -> None:
    out = subprocess.run([sys.executable, str(ROOT / "noe.py"), "schema"], capture_output=True, check=True,
                         cwd=ROOT, timeout=60).stdout
    assert json.loads(out) == _schema()


@pytest.fixture(scope="module")
def expert_service(small_terrain):
    from server.service import PlanningService

    with PlanningService(small_terrain, policies={},
                         options=ServiceOptions(render_workers=0, policy_workers=1)) as service:
        yield service


def test_get_schema_serves_it(expert_service) -> None:
    from server.http_transport import HttpServer

    http = HttpServer(expert_service, "127.0.0.1", 0)
    try:
        with urllib.request.urlopen(f"{http.url}/schema", timeout=30) as response:
            assert response.status == 200 and response.headers["Content-Type"] == "application/json"
            assert json.loads(response.read()) == _schema()
        with urllib.request.urlopen(f"{http.url}/healthz", timeout=30) as response:
            assert json.loads(response.read())["api_version"] == API_VERSION
    finally:
        http.close()


def test_the_zenoh_schema_queryable_serves_it(expert_service, listening) -> None:
    from server.client import NoeClient
    from server.session import ZenohSettings
    from server.zenoh_transport import ZenohServer

    server, endpoint = listening(lambda e: ZenohServer(expert_service, ZenohSettings(listen=(e,), prefix="noeschema")))
    try:
        with NoeClient(endpoint, prefix="noeschema") as client:
            assert client.schema() == _schema()
            assert client.health().api_version == API_VERSION
    finally:
        server.close()
