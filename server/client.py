"""A small typed client of the planning server over zenoh: what the console and the tests use.

    from server.client import NoeClient
    from server.messages import GoalPoint, PlanRequest, StartPose

    with NoeClient("tcp/127.0.0.1:7447") as client:
        print(client.health().planners)
        reply = client.plan(PlanRequest("ours", StartPose(500, 500), GoalPoint(560, 540)))
        print(reply.length_m, reply.mean_z_m)

The client opens its own zenoh session in client mode, connected to the server's endpoint, with
multicast scouting off. Error replies raise :class:`ServerError` carrying the server's message.
A server started with ``--token-file`` wants ``NoeClient(..., token=read_token(FILE))``: every
query then carries the attachment ``Bearer <token>`` (:mod:`server.access`); ``zenoh_config``
names a zenoh config file (TLS, say) the session starts from (:mod:`server.session`).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any, TypeVar

from terrains.errors import NoeError

from .access import bearer
from .messages import (
    ErrorReply,
    FlightRequest,
    FlightStarted,
    Health,
    Message,
    MessageError,
    MissionRequest,
    PlanProgress,
    PlanReply,
    PlanRequest,
    TerrainReply,
    VehiclePlan,
    VehiclePose,
)
from .scaleout import ServerPool
from .session import DEFAULT_ENDPOINT, ZenohSettings

M = TypeVar("M", bound=Message)

QUERY_MARGIN_S = 15.0
"""Added to a request's own budget before the client gives up waiting for the reply."""
DEFAULT_PLAN_WAIT_S = 60.0
"""How long to wait for a plan whose request names no budget (the server applies its default)."""


class ServerError(NoeError):
    """The server answered with an error reply, or did not answer at all."""


class NoeClient:
    """Requests plans, health and the terrain; starts flights and follows their poses and plans."""

    def __init__(self, endpoint: str = DEFAULT_ENDPOINT, prefix: str = "noe", *, token: str | None = None,
                 zenoh_config: str = "") -> None:
        self.endpoint = endpoint
        """The server's zenoh endpoint this client is connected to."""
        self.prefix = prefix
        """The server's key prefix."""
        self._session = ZenohSettings(mode="client", listen=(), connect=(endpoint,), prefix=prefix,
                                      config_file=zenoh_config).open()
        self._attachment = bearer(token) if token is not None else None
        import zenoh

        self._source = zenoh.SourceInfo(self._session.id, 0)
        """Sent with every query: the server counts its per-client limits by this session's id (``server.clients``)."""
        self._subscribers: list[Any] = []
        self.pool = ServerPool(self._session, prefix, attachment=self._attachment)
        """The live servers under the prefix; each plan goes to one of them (``server.scaleout``)."""

    # -- queries ----------------------------------------------------------------------------

    def plan(self, request: PlanRequest) -> PlanReply:
        """One plan; raises :class:`ServerError` with the server's message on a bad request."""
        wait = (request.timeout_s or DEFAULT_PLAN_WAIT_S) + QUERY_MARGIN_S
        with self.pool.route("plan") as name:
            return self._query(name, request.to_json(), PlanReply, wait)

    def health(self, timeout_s: float = 5.0) -> Health:
        return self._query("health", None, Health, timeout_s)

    def servers(self, timeout_s: float = 5.0) -> list[Health]:
        """The health of every server under the prefix, each with its ``server_id``."""
        return self.pool.health_all(timeout_s)

    def terrain(self, timeout_s: float = 30.0) -> TerrainReply:
        """The server's elevation grid (``.elevation_map()`` rebuilds the map)."""
        return self._query("terrain", None, TerrainReply, timeout_s)

    def schema(self, timeout_s: float = 5.0) -> dict[str, Any]:
        """The server's JSON Schema of every message (what ``noe schema`` prints)."""
        return json.loads(self._get("schema", None, timeout_s))

    def mission(self, request: MissionRequest, timeout_s: float = 30.0) -> str:
        """A path as a mission file's text (``noe/mission``); a path that would leave the band is a
        :class:`ServerError` saying where."""
        return self._get("mission", request.to_json(), timeout_s).decode()

    def fly(self, request: FlightRequest, timeout_s: float = 10.0) -> str:
        """Start a simulated flight; returns its vehicle id. Subscribe before calling to see every pose."""
        return self._query("fly", request.to_json(), FlightStarted, timeout_s).vehicle_id

    def _query(self, name: str, payload: bytes | None, reply_type: type[M], timeout_s: float) -> M:
        try:
            return reply_type.from_json(self._get(name, payload, timeout_s))
        except MessageError as exc:
            raise ServerError(f"{self.prefix}/{name}: unreadable reply: {exc}") from None

    def _get(self, name: str, payload: bytes | None, timeout_s: float) -> bytes:
        """The first reply's payload; an error reply, or none, is a :class:`ServerError`."""
        key = f"{self.prefix}/{name}"
        replies = self._session.get(key, payload=payload, attachment=self._attachment, timeout=timeout_s,
                                    source_info=self._source)
        for reply in replies:
            if reply.ok is not None:
                return bytes(reply.ok.payload.to_bytes())
            raise ServerError(_error_text(reply.err.payload.to_bytes(), key, timeout_s))
        raise ServerError(f"no planning server answered on {key} at {self.endpoint}")

    # -- subscriptions ----------------------------------------------------------------------

    def subscribe_poses(self, vehicle_id: str, callback: Callable[[VehiclePose], None]) -> Any:
        """Call ``callback`` with each pose of a vehicle (``"*"``: every vehicle); returns the subscriber."""
        return self._subscribe(f"{self.prefix}/vehicle/{vehicle_id}/pose", VehiclePose, callback)

    def subscribe_plans(self, vehicle_id: str, callback: Callable[[VehiclePlan], None]) -> Any:
        """Call ``callback`` with each plan a vehicle makes (``"*"``: every vehicle); returns the subscriber."""
        return self._subscribe(f"{self.prefix}/vehicle/{vehicle_id}/plan", VehiclePlan, callback)

    def subscribe_progress(self, request_id: str, callback: Callable[[PlanProgress], None]) -> Any:
        """Call ``callback`` with the progress of the plan request that names ``request_id``
        (subscribe before sending it); returns the subscriber."""
        return self._subscribe(f"{self.prefix}/plan/progress/{request_id}", PlanProgress, callback)

    def unsubscribe(self, subscriber: Any) -> None:
        """Undeclare a subscriber this client made (one that follows a single request, say)."""
        if subscriber in self._subscribers:
            self._subscribers.remove(subscriber)
            subscriber.undeclare()

    def _subscribe(self, key: str, message: type[M], callback: Callable[[M], None]) -> Any:
        def on_sample(sample: Any) -> None:
            callback(message.from_json(sample.payload.to_bytes()))

        subscriber = self._session.declare_subscriber(key, on_sample)
        self._subscribers.append(subscriber)
        return subscriber

    # -- lifetime ---------------------------------------------------------------------------

    def close(self) -> None:
        """Undeclare the subscribers and close the session (a live subscriber can hang exit)."""
        for subscriber in self._subscribers:
            subscriber.undeclare()
        self._subscribers.clear()
        self.pool.close()
        if not self._session.is_closed():
            self._session.close()

    def __enter__(self) -> NoeClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _error_text(payload: bytes, key: str, timeout_s: float) -> str:
    """The server's ``ErrorReply.error``, or zenoh's own error (e.g. ``Timeout``) said plainly."""
    try:
        return ErrorReply.from_json(payload).error
    except MessageError:
        text = payload.decode(errors="replace")
        if text.strip().lower() == "timeout":
            return f"{key}: no reply within {timeout_s:.0f} s"
        return f"{key}: {text}"
