"""How a failed request is answered: one rule for zenoh and HTTP alike.

Every request gets an id (:func:`new_request_id`) before any work; the transport calls
:func:`failure_reply` with whatever its handler raised and sends the result (zenoh ``reply_err``
with the JSON, HTTP the status and the JSON):

- a :class:`~server.errors.RequestError` is the answer to a bad request (malformed or out of
  bounds: 400, too large: 413, a client over its limit: 429, planner not loaded, a render lost
  twice or the server busy: 503, timed out: 504). It is
  the client's business: the server logs nothing above debug, and never a traceback (one warning
  line for the handled failures of our own that answer 500: expert workers that died under a
  request and its retry);
- anything else is a bug of ours: the client gets status 500 with ``internal error in request
  <id>: <type>: <message>`` and the server logs it once, in one line (request id, what was asked,
  the exception and the line that raised it), so a log reader can find the request from the
  reply and the reply from the log. No traceback: one request, one line.
"""

from __future__ import annotations

import logging
import traceback
import uuid
from pathlib import Path

from .errors import RequestError
from .messages import ErrorReply

log = logging.getLogger(__name__)


def new_request_id() -> str:
    """A short unique id, echoed in the reply (error or not), metrics and the log."""
    return uuid.uuid4().hex[:12]


def failure_reply(exc: BaseException, request_id: str, what: str) -> tuple[int, ErrorReply]:
    """The status and the error reply for a request that raised ``exc``; ``what`` names the request
    in the log (``noe/plan``, ``POST /plan``). An internal error is logged here, once."""
    if isinstance(exc, RequestError):
        if exc.status == 500:  # handled, but the server's fault (expert workers died under it)
            log.warning("request %s (%s) failed: %s", request_id, what, _one_line(str(exc)))
        else:
            log.debug("request %s (%s) refused: %s", request_id, what, exc)
        return exc.status, ErrorReply(str(exc), request_id)
    log.error("internal error in request %s (%s): %s: %s at %s", request_id, what, type(exc).__name__,
              _one_line(str(exc)), _origin(exc))
    return 500, ErrorReply(f"internal error in request {request_id}: {type(exc).__name__}: {_one_line(str(exc))}",
                           request_id)


def _origin(exc: BaseException) -> str:
    """``file:line in function`` of the innermost frame that raised ``exc``."""
    frames = traceback.extract_tb(exc.__traceback__)
    if not frames:
        return "an unknown place"
    last = frames[-1]
    return f"{Path(last.filename).name}:{last.lineno} in {last.name}"


def _one_line(text: str, limit: int = 300) -> str:
    flat = " ".join(text.split())
    return flat if len(flat) <= limit else flat[: limit - 3] + "..."
