"""zenoh session settings, shared by the server and its clients, and their TOML form.

Everything binds to loopback unless configured otherwise (docs/CONVENTIONS.md, "Traps": a peer's default listen
binds every interface, so the listen endpoint is always set explicitly) and multicast scouting
is off, so two servers on one machine never find each other by accident.

A ``noe.toml`` for ``noe serve --config``::

    [zenoh]
    mode = "peer"                        # peer | router | client
    listen = ["tcp/127.0.0.1:7447"]
    connect = []
    prefix = "noe"
    multicast_scouting = false
    config_file = ""                     # a zenoh config file (JSON5): TLS, access control; see below

    [http]
    host = "127.0.0.1"
    port = 8765                          # 0 turns HTTP off

    [planners]
    bc = "models/checkpoints/bc.pt"
    ours = "models/checkpoints/ours.pt"
    policies = ["runs/fw"]               # folders of further pairs (bc.pt/ours.pt or .onnx), one per vehicle world
    expert_workers = 1
    render_workers = 2                   # renderer processes; default one per core; 0 renders in the server process
    render_threads = 0                   # llvmpipe threads per renderer process; 0 draws in its own thread; "auto": llvmpipe's
    policy_workers = 4                   # policy threads; default two per renderer process
    plans_per_client = 1                 # one client's policy plans running at once; default a quarter of the policy threads
    queries_per_client_s = 50            # one client's queries a second (a burst of twice that); over it: busy
    render = "subpixel"                  # subpixel | training | full
    policy_backend = "onnx"              # onnx (onnxruntime, no torch) | torch
    terrain = ""                         # empty: the embedded default terrain

A zenoh config file (``[zenoh] config_file``, ``noe serve|console --zenoh-config FILE.json5``) is
zenoh's own JSON5 configuration, for what noe has no setting of its own: TLS
(``transport/link/tls``), access control (``access_control``), TLS endpoints. It is the base of the
session's configuration; noe's mode, endpoints and scouting are put over it only where the file
leaves zenoh's default, so what the file sets, it decides (docs/deploying.md has an example).
"""

from __future__ import annotations

import json
import random
import socket
import typing
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import tomllib

from terrains.errors import NoeError, alternatives

from .clients import QUERIES_PER_CLIENT_S
from .render_detail import RENDER_MODES, RenderMode

if TYPE_CHECKING:
    from models.policy.inference import PolicyBackend

CONFIG_DECIDES = ("mode", "listen/endpoints", "connect/endpoints", "scouting/multicast/enabled")
"""The keys noe sets in a session's configuration, unless a zenoh config file sets them."""
MAX_MESSAGE_KEY = "transport/link/rx/max_message_size"
"""zenoh's limit on the size of a message a session assembles (1 GiB by default)."""

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where the server listens and clients connect by default (docs/CONVENTIONS.md, "The wire")."""

SessionMode = Literal["peer", "router", "client"]
"""How a zenoh session takes part in the network."""
SESSION_MODES: tuple[SessionMode, ...] = typing.get_args(SessionMode)


@dataclass(frozen=True)
class ZenohSettings:
    """How a zenoh session is opened."""

    mode: SessionMode = "peer"
    """zenoh session mode; the server is a peer (or a router), clients are clients."""
    listen: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    """Endpoints to listen on; always explicit, never every interface."""
    connect: tuple[str, ...] = ()
    """Endpoints to connect to (a router, or another peer)."""
    prefix: str = "noe"
    """Key-expression prefix: ``<prefix>/plan``, ``<prefix>/vehicle/<id>/pose``, ..."""
    multicast_scouting: bool = False
    """Discover peers by UDP multicast; off so that nothing is found by accident."""
    config_file: str = ""
    """A zenoh config file (JSON5) the session's configuration starts from; empty: none."""

    def __post_init__(self) -> None:
        if self.mode not in SESSION_MODES:
            raise NoeError(f"zenoh mode must be {alternatives(SESSION_MODES)}, got {self.mode!r}")
        if not self.prefix or self.prefix.startswith("/") or self.prefix.endswith("/") or "*" in self.prefix:
            raise NoeError(f"key prefix must be a plain key like 'noe' or 'fleet/noe', got {self.prefix!r}")
        if self.mode == "client" and not self.connect:
            raise NoeError("a zenoh client needs at least one connect endpoint")
        for endpoint in (*self.listen, *self.connect):
            if "/" not in endpoint:
                raise NoeError(f"zenoh endpoint must look like tcp/127.0.0.1:7447, got {endpoint!r}")

    def open(self, max_message_bytes: int | None = None) -> Any:
        """An open ``zenoh.Session``; the caller closes it. ``max_message_bytes``: the largest message
        the session assembles (``None``: zenoh's default, 1 GiB; a config file's own setting wins)."""
        import zenoh

        config = self._base_config()
        default = zenoh.Config()
        ours = dict(zip(CONFIG_DECIDES, (self.mode, list(self.listen) if self.mode != "client" else [],
                                         list(self.connect), self.multicast_scouting), strict=True))
        for key, value in ours.items():
            if config.get_json(key) == default.get_json(key):
                config.insert_json5(key, json.dumps(value))
        if max_message_bytes is not None and config.get_json(MAX_MESSAGE_KEY) == default.get_json(MAX_MESSAGE_KEY):
            config.insert_json5(MAX_MESSAGE_KEY, json.dumps(max_message_bytes))
        try:
            return zenoh.open(config)
        except zenoh.ZError as exc:
            raise NoeError(f"cannot open the zenoh session ({self.mode}, listen {list(self.listen)}, "
                           f"connect {list(self.connect)}): {_reason(exc)}") from None

    def _base_config(self) -> Any:
        """A fresh ``zenoh.Config``, or the config file's."""
        import zenoh

        if not self.config_file:
            return zenoh.Config()
        try:
            return zenoh.Config.from_file(self.config_file)
        except zenoh.ZError as exc:
            raise NoeError(f"zenoh config {self.config_file}: {_reason(exc)}") from None


def _reason(exc: Exception) -> str:
    """zenoh's error on one line, without the source line it appends (`` at /root/.cargo/...``)."""
    return " ".join(str(exc).split(" at /")[0].split())


@dataclass(frozen=True)
class ServiceOptions:
    """How the planning service runs its planners (the tuning half of ``[planners]``)."""

    expert_workers: int = 1
    """Processes that run the expert (each holds the GIL while it solves)."""
    render_workers: int | None = None
    """Renderer processes (``terrains.render_pool``); ``None``: one per core; 0: render in the server
    process, one at a time (kept as the serving benchmark's baseline)."""
    render_threads: int | Literal["auto"] = 0
    """llvmpipe's rasteriser threads per renderer process: 0 draws in the renderer's own thread (the
    pool already runs one process per core); ``"auto"``: llvmpipe's default, one per core, for a
    machine shared with heavy jobs (``terrains.render_pool``)."""
    policy_workers: int | None = None
    """Threads that run the policies (rendering through the renderers); ``None``: two per renderer process."""
    plans_per_client: int | None = None
    """Policy plan requests of one client (:mod:`server.clients`: over HTTP a host) running at once;
    the rest wait in line for their turn; ``None``: a quarter of the policy threads, at least 1."""
    queries_per_client_s: float = QUERIES_PER_CLIENT_S
    """Queries (zenoh and HTTP) one client may send a second, with a burst of twice as many
    (:class:`server.clients.QueryRate`); over it a query is answered busy without being read
    (over zenoh after :data:`server.zenoh_transport.REFUSAL_DELAY_S`)."""
    render: RenderMode = "subpixel"
    """Policy cameras' mesh detail (:mod:`server.render_detail`): within a pixel of the map (fastest),
    the training renderer's, or every cell."""
    policy_backend: PolicyBackend = "onnx"
    """What runs the policies: onnxruntime on their ONNX exports (no torch needed), or torch on the checkpoints."""

    def __post_init__(self) -> None:
        from models.policy.inference import BACKENDS  # the server's settings only: clients load no models

        if self.render not in RENDER_MODES:
            raise NoeError(f"render must be {alternatives(RENDER_MODES)}, got {self.render!r}")
        if self.policy_backend not in BACKENDS:
            raise NoeError(f"policy_backend must be {alternatives(BACKENDS)}, got {self.policy_backend!r}")
        if self.render_threads != "auto" and (not isinstance(self.render_threads, int) or self.render_threads < 0):
            raise NoeError(f"render_threads must be a non-negative integer or 'auto', got {self.render_threads!r}")
        if isinstance(self.queries_per_client_s, bool) or not isinstance(self.queries_per_client_s, int | float) \
                or not self.queries_per_client_s >= 1:
            raise NoeError(f"queries_per_client_s must be at least 1, got {self.queries_per_client_s!r}")
        for name, least in (("expert_workers", 1), ("policy_workers", 1), ("plans_per_client", 1),
                            ("render_workers", 0)):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or value < least):
                raise NoeError(f"{name} must be at least {least}, got {value!r}")


@dataclass(frozen=True)
class ServerSettings(ServiceOptions):
    """Everything ``noe serve`` is configured with (TOML file first, then flags): the service's
    options, where it listens and what it loads."""

    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    """The server's zenoh session."""
    http_host: str = "127.0.0.1"
    """HTTP bind address; loopback by default."""
    http_port: int = 8765
    """HTTP port; 0 turns the HTTP server off."""
    terrain: str = ""
    """Terrain file (GeoTIFF, .npy, .npz); empty: the embedded default terrain."""
    bc: str = ""
    """BC checkpoint; empty: ``models/checkpoints/bc.pt`` if it exists."""
    ours: str = ""
    """Combined-method checkpoint; empty: ``models/checkpoints/ours.pt`` if it exists."""
    vehicles: tuple[str, ...] = ()
    """Vehicle profiles (``.toml`` files, ``models.vehicle``) requests may name besides the built-ins."""
    policies: tuple[str, ...] = ()
    """Folders of further policy pairs (``server.vehicles.PolicyPair``), after ``bc``/``ours`` and
    before the shipped ``models/checkpoints/<vehicle>/`` (served only with the shipped ``bc``/``ours``)."""

    def __post_init__(self) -> None:
        if not 0 <= self.http_port < 65536:
            raise NoeError(f"http port must be in 0..65535, got {self.http_port}")
        for name in ("vehicles", "policies"):
            object.__setattr__(self, name, tuple(getattr(self, name)))  # a TOML list
        super().__post_init__()


def load_settings(path: str | Path | None, **overrides: Any) -> ServerSettings:
    """Settings from a TOML file (or defaults), then ``overrides`` whose value is not None."""
    raw: dict[str, Any] = {}
    if path:
        try:
            raw = tomllib.loads(Path(path).read_text())
        except tomllib.TOMLDecodeError as exc:
            raise NoeError(f"config {path}: {exc}") from None
    unknown = set(raw) - {"zenoh", "http", "planners"}
    if unknown:
        raise NoeError(f"config {path}: unknown section [{sorted(unknown)[0]}] (expected zenoh, http, planners)")
    zenoh_raw = _section(raw, "zenoh", ZenohSettings, path)
    for key in ("listen", "connect"):
        if key in zenoh_raw:
            zenoh_raw[key] = tuple(zenoh_raw[key])
    http = raw.get("http", {})
    flat = {**{f"http_{k}": v for k, v in http.items()}, **raw.get("planners", {})}
    zen_over = {k: v for k, v in overrides.items() if k in {f.name for f in fields(ZenohSettings)} and v is not None}
    rest = {k: v for k, v in overrides.items() if k not in zen_over and v is not None
            and k not in {f.name for f in fields(ZenohSettings)}}
    try:
        zen = replace(ZenohSettings(**zenoh_raw), **zen_over)
        return ServerSettings(zenoh=zen, **{**flat, **rest})
    except TypeError as exc:
        raise NoeError(f"config {path}: {exc}") from None


def _section(raw: dict[str, Any], name: str, cls: type, path: Any) -> dict[str, Any]:
    section = dict(raw.get(name, {}))
    unknown = set(section) - {f.name for f in fields(cls)}
    if unknown:
        raise NoeError(f"config {path}: unknown key {sorted(unknown)[0]!r} in [{name}]")
    return section


EPHEMERAL_PORTS_START = 32768
"""Linux hands ports from here up (``ip_local_port_range``) to every outgoing connection."""


def free_loopback_port() -> int:
    """A TCP port on loopback that nothing listens on now, for a server a test or script starts.

    Drawn below Linux's ephemeral range: a port the kernel picks with ``bind(0)`` lies in that range,
    and any outgoing connection on the machine may take it as its local port before the server
    binds it (seconds later, on a loaded machine), which the server then sees as "address in use".
    """
    rng = random.SystemRandom()
    for _ in range(200):
        port = rng.randrange(20000, EPHEMERAL_PORTS_START)
        with socket.socket() as sock:
            try:
                sock.bind(("127.0.0.1", port))
            except OSError:
                continue
        return port
    raise NoeError(f"no free loopback port in 20000..{EPHEMERAL_PORTS_START - 1}")
