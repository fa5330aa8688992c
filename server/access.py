"""Who may ask: the optional bearer token, and the HTTP server's Origin and Host rules.

- **Token** (``noe serve --token-file FILE``): every HTTP request carries
  ``Authorization: Bearer <token>`` (else 401), every zenoh query the attachment
  ``Bearer <token>`` (else an error reply), compared in constant time. Without a token file,
  nothing is asked.
- **Origin** (always on): a request with an ``Origin`` header comes from a web page, and no page
  of ours calls the HTTP API, so it is refused (403) unless the origin is allowed
  (``--allow-origin``): a page the operator visits cannot POST to ``127.0.0.1:8765/plan``.
- **Host** (always on): the ``Host`` header must be an IP address, a name without a dot
  (``localhost``, a Compose service, the machine's own name), or a name allowed
  (``--allow-host``): a DNS-rebinding page reaches the server under its own domain's name, and is
  refused (403).

docs/deploying.md says how they fit with zenoh's TLS and access control.
"""

from __future__ import annotations

import hmac
import ipaddress
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from terrains.errors import NoeError

MIN_TOKEN_CHARS = 16
"""A token shorter than this is refused: ``secrets.token_urlsafe(32)`` makes 43."""
BEARER = "Bearer "
"""How a token is presented, on HTTP (``Authorization``) and zenoh (the query's attachment) alike."""
ANY = "*"
"""In ``--allow-origin`` or ``--allow-host``: every origin, every name."""


def read_token(path: str | Path) -> str:
    """The token in ``path`` (surrounding whitespace dropped), at least :data:`MIN_TOKEN_CHARS` long."""
    try:
        token = Path(path).read_text().strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise NoeError(f"token file {path}: cannot read it ({exc})") from None
    if len(token) < MIN_TOKEN_CHARS or any(c.isspace() for c in token) or not token.isprintable():
        raise NoeError(f"token file {path}: the token must be one word of at least {MIN_TOKEN_CHARS} printable "
                       "characters (make one with: python -c 'import secrets; print(secrets.token_urlsafe(32))')")
    return token


def bearer(token: str) -> str:
    """The credential for ``token``: ``Bearer <token>``."""
    return BEARER + token


def token_matches(presented: str | None, token: str) -> bool:
    """Whether ``presented`` (an ``Authorization`` header or an attachment) is ``Bearer <token>``."""
    if presented is None:
        return False
    return hmac.compare_digest(presented.strip().encode(errors="replace"), bearer(token).encode())


def query_refusal(query: Any, token: str | None) -> str | None:
    """Why a zenoh query is refused (its attachment is not ``Bearer <token>``), or None to serve it."""
    if token is None:
        return None
    attachment = query.attachment
    presented = attachment.to_bytes().decode(errors="replace") if attachment is not None else None
    if token_matches(presented, token):
        return None
    return ("this server needs a token: send the attachment 'Bearer <token>' with the query"
            if presented is None else "wrong token")


@dataclass(frozen=True)
class HttpAccess:
    """What the HTTP server asks of a request before it reads its body."""

    token: str | None = None
    """The bearer token every request must carry; ``None``: none asked."""
    allow_origins: tuple[str, ...] = ()
    """Origins (``https://app.example.org``) whose pages may call the API; ``*``: any."""
    allow_hosts: tuple[str, ...] = ()
    """Names with a dot the server may be reached under (besides IP addresses and dotless names); ``*``: any."""

    def __post_init__(self) -> None:
        if self.token is not None and len(self.token) < MIN_TOKEN_CHARS:
            raise NoeError(f"token must be at least {MIN_TOKEN_CHARS} characters")
        for origin in self.allow_origins:
            parts = urlsplit(origin)
            if origin != ANY and (parts.scheme not in ("http", "https") or not parts.netloc or parts.path):
                raise NoeError(f"allowed origin must look like https://app.example.org[:port] or *, got {origin!r}")

    def refusal(self, method: str, headers: Any) -> tuple[int, str] | None:
        """The status (403 or 401) and message for a request that fails the Host, Origin or token
        rule, in that order; None to serve it. A browser's preflight (``OPTIONS``) from an allowed
        origin needs no token: browsers send none with it."""
        host = headers.get("Host")
        if host is not None and not self._host_allowed(host):
            return 403, (f"host {host[:100]!r} is not this server's: reach it by IP address or localhost, "
                         "or start it with --allow-host NAME")
        origin = headers.get("Origin")
        if origin is not None and not self.origin_allowed(origin):
            return 403, (f"cross-origin request from {origin[:100]!r} refused: start the server with "
                         "--allow-origin ORIGIN to allow that page")
        if method == "OPTIONS" and origin is not None:
            return None
        if self.token is not None and not token_matches(headers.get("Authorization"), self.token):
            return 401, ("this server needs a token: send the header 'Authorization: Bearer <token>'"
                         if headers.get("Authorization") is None else "wrong token")
        return None

    def origin_allowed(self, origin: str) -> bool:
        return ANY in self.allow_origins or origin.rstrip("/") in self.allow_origins

    def _host_allowed(self, host: str) -> bool:
        name = _host_name(host)
        if name is None:
            return False
        if "." not in name or name.endswith(".localhost") or ANY in self.allow_hosts:
            return True  # localhost, a container's or machine's own name: no page can rebind those
        try:
            ipaddress.ip_address(name)
        except ValueError:
            return name in {h.lower() for h in self.allow_hosts}
        return True


def _host_name(host: str) -> str | None:
    """The name in a ``Host`` header (``[::1]:8765`` -> ``::1``, ``Example.org:80`` -> ``example.org``)."""
    try:
        name = urlsplit(f"//{host.strip()}").hostname
    except ValueError:
        return None
    return name.rstrip(".").lower() if name else None
