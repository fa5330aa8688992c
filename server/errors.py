"""The error a request is answered with: raised anywhere in the service, mapped to a status by
:mod:`server.failures`, the same over zenoh and HTTP."""

from __future__ import annotations

from terrains.errors import NoeError

from .messages import MessageError, PayloadTooLarge


class RequestError(NoeError):
    """A request that cannot be answered; ``status`` is the HTTP status it maps to."""

    def __init__(self, message: str, status: int = 400) -> None:
        super().__init__(message)
        self.status = status

    @classmethod
    def of(cls, exc: MessageError) -> RequestError:
        """A payload the schema refused: 413 when it is too large, else 400."""
        return cls(str(exc), 413 if isinstance(exc, PayloadTooLarge) else 400)


SHUTTING_DOWN = "the planning server is shutting down"
"""The 503 that requests in flight (and any that arrive) get once the service closes."""
