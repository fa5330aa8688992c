"""``noe serve``: the planning server, over zenoh and HTTP, until SIGINT or SIGTERM; ``noe schema``: its wire schema.

    noe serve                                   # default terrain, shipped checkpoints, loopback only
    noe serve --terrain T.tif --ours ours.pt --bc bc.pt
    noe serve --terrain jacksboro.tif --policies runs/fw   # the paper pair and a fixed-wing pair beside it
    noe serve --config noe.toml                 # see server/session.py for the TOML form
    noe serve --mode router --listen tcp/0.0.0.0:7447 --http-port 0   # reachable by others, no HTTP
    noe serve --policy-backend torch            # run the checkpoints on torch (default: onnxruntime)
    noe serve --token-file token.txt            # every HTTP request and zenoh query must carry the token
    noe serve --zenoh-config zenoh.json5        # zenoh's own config (TLS, access control) as the base
    noe schema > noe-schema.json                # the JSON Schema of every request and reply

A request names bc or ours; with several pairs the server picks the one trained for the request's
vehicle, else one whose world scales to it (docs/vehicles.md). Flags override the TOML file, which
overrides the defaults. Every endpoint is on loopback unless
configured otherwise; HTTP refuses web pages (Origin) and names (Host) not allowed: see
docs/deploying.md.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from models.policy.inference import BACKENDS

from .render_detail import RENDER_MODES
from .session import SESSION_MODES


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("serve", help="run the planning server (zenoh + HTTP)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--terrain", help="terrain file (GeoTIFF, .npy, .npz); default: the embedded terrain")
    p.add_argument("--config", help="TOML settings file ([zenoh], [http], [planners])")
    p.add_argument("--listen", action="append", help="zenoh endpoint to listen on (repeatable)")
    p.add_argument("--connect", action="append", help="zenoh endpoint to connect to (repeatable)")
    p.add_argument("--mode", choices=SESSION_MODES, help="zenoh session mode (default peer)")
    p.add_argument("--prefix", help="key-expression prefix (default noe)")
    p.add_argument("--http-host", help="HTTP bind address (default 127.0.0.1)")
    p.add_argument("--http-port", type=int, help="HTTP port (default 8765; 0 turns HTTP off)")
    p.add_argument("--bc", help="BC checkpoint (default models/checkpoints/bc.pt)")
    p.add_argument("--ours", help="combined-method checkpoint (default models/checkpoints/ours.pt)")
    p.add_argument("--policies", action="append", metavar="DIR",
                   help="a folder of a further policy pair (bc.pt, ours.pt and/or their .onnx), trained for another "
                        "vehicle (repeatable; with the shipped bc and ours, models/checkpoints/<vehicle>/ folders "
                        "are served too); a request's bc or ours is the pair's trained for its vehicle, else one "
                        "whose world scales to it")
    p.add_argument("--expert-workers", type=int, help="expert processes (default 1)")
    p.add_argument("--vehicle", action="append", metavar="FILE.toml",
                   help="a vehicle profile requests may name besides paper and fixed-wing (repeatable; "
                        "docs/vehicles.md)")
    p.add_argument("--render-workers", type=int,
                   help="renderer processes, one GL context each (default: one per core; 0 renders in the "
                        "server process, one at a time: the serving benchmark's baseline)")
    p.add_argument("--render-threads", type=_render_threads,
                   help="llvmpipe threads per renderer process (default 0: each draws in its own thread, "
                        "the pool already runs one per core; auto: llvmpipe's own, for a machine shared with heavy jobs)")
    p.add_argument("--policy-workers", type=int, help="policy threads (default: two per renderer process)")
    p.add_argument("--plans-per-client", type=int,
                   help="policy plan requests of one client running at once, the rest wait their turn (default: "
                        "a quarter of the policy threads, at least 1; over HTTP a client is a host: raise it "
                        "behind a proxy)")
    p.add_argument("--queries-per-client-s", type=float,
                   help="queries (zenoh and HTTP) one client may send a second, with a burst of twice as many; "
                        "over it a zenoh query is answered busy after 1 s, an HTTP one 503 at once (default 50; over HTTP a "
                        "client is a host: raise it behind a proxy)")
    p.add_argument("--render", choices=RENDER_MODES,
                   help="policy cameras' mesh detail: subpixel (default: within a pixel of the map), "
                        "training (the collection renderer's) or full (every cell)")
    p.add_argument("--policy-backend", choices=BACKENDS,
                   help="what runs the policies: onnx (default: onnxruntime on the checkpoints' ONNX exports, "
                        "no torch needed) or torch")
    _add_access_arguments(p)
    p.set_defaults(func=run_serve)
    schema = subparsers.add_parser(
        "schema", help="print the JSON Schema of every wire message",
        description="Print the JSON Schema (draft 2020-12) of every request, reply and publication of the planning "
                    "server, made from server/messages.py: the document GET /schema and <prefix>/schema serve.")
    schema.set_defaults(func=run_schema)


def _add_access_arguments(p: argparse.ArgumentParser) -> None:
    """``--token-file``, ``--allow-origin``, ``--allow-host`` and ``--zenoh-config`` (docs/deploying.md)."""
    p.add_argument("--token-file", help="file holding a bearer token every HTTP request (Authorization: Bearer "
                                        "TOKEN) and zenoh query (attachment 'Bearer TOKEN') must carry")
    p.add_argument("--allow-origin", action="append", metavar="ORIGIN",
                   help="a web page origin (https://app.example.org) allowed to call the HTTP API, or * "
                        "(repeatable; default: none, a request with an Origin header is refused)")
    p.add_argument("--allow-host", action="append", metavar="NAME",
                   help="a host name the HTTP API may be reached under besides IP addresses and localhost, "
                        "or * (repeatable; refuses DNS rebinding)")
    p.add_argument("--zenoh-config", metavar="FILE.json5",
                   help="zenoh config file (TLS, access control) the session starts from; what it sets wins")


def _render_threads(text: str) -> int | str:
    if text == "auto":
        return text
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer or 'auto', got {text!r}")
    return value


def build_service(settings: Any) -> Any:
    """The :class:`PlanningService` that ``settings`` describe (terrain, checkpoints, workers)."""
    from models.vehicle import load_vehicle
    from terrains import default_terrain, load_terrain

    from .policy_runner import vehicle_folders
    from .service import SHIPPED_CHECKPOINTS, PlanningService

    vehicles = [load_vehicle(spec) for spec in settings.vehicles]
    emap = load_terrain(settings.terrain) if settings.terrain else default_terrain()
    policies = {name: Path(getattr(settings, name) or SHIPPED_CHECKPOINTS / f"{name}.pt") for name in ("bc", "ours")}
    named = {Path(folder).resolve() for folder in settings.policies}
    shipped = [] if settings.bc or settings.ours else vehicle_folders(SHIPPED_CHECKPOINTS)  # they come together
    folders = [*settings.policies, *(f for f in shipped if f.resolve() not in named)]
    return PlanningService(emap, policies=policies, options=settings, prefix=settings.zenoh.prefix, vehicles=vehicles,
                           policy_folders=folders)


def interrupt_on_signals() -> None:
    """Turn SIGINT and SIGTERM into KeyboardInterrupt, explicitly: a process started in the background
    by a non-interactive shell inherits SIGINT as ignored, and Python then installs no handler of its own
    (docs/CONVENTIONS.md, "Traps"). For start-up, which a Ctrl-C should abort wherever it is."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.default_int_handler)


@dataclass
class StopSignal:
    """Whether SIGINT or SIGTERM has arrived: a plain flag, because a handler runs between any two
    bytecodes of the main thread, inside an earlier handler too, and one that takes a lock
    (``threading.Event.set``) deadlocks when a second signal lands while the first holds it
    (docs/CONVENTIONS.md, "Traps")."""

    received: bool = False

    def wait(self, poll_s: float = 0.2) -> None:
        """Block until a stop signal has arrived: a look every ``poll_s`` (a handler does not end the
        sleep, PEP 475 resumes it), so within ``poll_s`` of the signal."""
        while not self.received:
            time.sleep(poll_s)


def stop_on_signals() -> StopSignal:
    """A :class:`StopSignal` that SIGINT or SIGTERM sets: for the serving loop, whose clean-up a second
    Ctrl-C must not cut short."""
    stop = StopSignal()

    def handle(*_: object) -> None:
        stop.received = True

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handle)
    return stop


def run_serve(args: argparse.Namespace) -> int:
    from .session import load_settings

    interrupt_on_signals()
    settings = load_settings(
        args.config, mode=args.mode, prefix=args.prefix, http_host=args.http_host, http_port=args.http_port,
        listen=tuple(args.listen) if args.listen else None, connect=tuple(args.connect) if args.connect else None,
        terrain=args.terrain, bc=args.bc, ours=args.ours, expert_workers=args.expert_workers,
        policy_workers=args.policy_workers, plans_per_client=args.plans_per_client,
        queries_per_client_s=args.queries_per_client_s,
        render_workers=args.render_workers,
        render_threads=args.render_threads, render=args.render,
        policy_backend=args.policy_backend, config_file=args.zenoh_config,
        vehicles=tuple(args.vehicle) if args.vehicle else None, policies=tuple(args.policies) if args.policies else None)
    access = http_access(args)
    from .http_transport import HttpServer
    from .zenoh_transport import ZenohServer

    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    print("noe serve: loading terrain and planners ...", file=sys.stderr)
    service = build_service(settings)
    zenoh_server = http_server = None
    try:
        service.warm_up()
        stop = stop_on_signals()
        zenoh_server = ZenohServer(service, settings.zenoh, token=access.token)
        if settings.http_port:
            http_server = HttpServer(service, settings.http_host, settings.http_port, access=access)
        _summary(service, settings, http_server, access)
        stop.wait()
        print("noe serve: shutting down", file=sys.stderr)
    finally:
        shut_down(service, zenoh_server, http_server)
    return 0


def http_access(args: argparse.Namespace) -> Any:
    """The :class:`~server.access.HttpAccess` the access flags describe (the token read from its file)."""
    from .access import HttpAccess, read_token

    token = read_token(args.token_file) if args.token_file else None
    return HttpAccess(token, tuple(args.allow_origin or ()), tuple(args.allow_host or ()))


SHUTDOWN_S = 8.0
"""The whole shutdown's budget: within the 10 s Docker (and systemd's default) leave between SIGTERM and SIGKILL."""


def run_schema(_args: argparse.Namespace) -> int:
    from .messages import schema_json

    sys.stdout.buffer.write(schema_json() + b"\n")
    return 0


def shut_down(service: Any, zenoh_server: Any, http_server: Any) -> None:
    """Stop in the order that answers every request in flight, within :data:`SHUTDOWN_S`: flights
    are told to end, the service closes (expert workers are ended, so requests waiting on them get
    a 503 at once), then each transport sends the replies in hand and closes, HTTP in at most half
    the time left, zenoh (flights' final poses too) in the rest."""
    deadline = time.monotonic() + SHUTDOWN_S
    if zenoh_server is not None:
        zenoh_server.flights.stop()
    service.close()
    if http_server is not None:
        http_server.close(grace_s=max(0.0, deadline - time.monotonic()) / 2)
    if zenoh_server is not None:
        zenoh_server.close(grace_s=max(0.0, deadline - time.monotonic()))


def _summary(service: Any, settings: Any, http_server: Any, access: Any) -> None:
    z = settings.zenoh
    sx, sy = service.emap.size_m
    lines = [
        f"terrain {service.terrain_id}: {sx:g} m x {sy:g} m at {service.emap.resolution_m:g} m",
        f"planners: {', '.join(service.planners) or 'none'}",
        *[f"  {name}: {policy.source} on {policy.backend}, trained in world {pair.worlds[name].name}"
          for pair in service.pairs for name, policy in pair.policies.items()],
        *[f"  {name} unavailable: {why}" for name, why in service.missing.items()],
        f"zenoh {z.mode}: listen {', '.join(z.listen) or '-'}; connect {', '.join(z.connect) or '-'}; "
        f"prefix {z.prefix}/",
        f"http: {http_server.url if http_server else 'off'}; policy cameras rendered {settings.render} "
        f"(lod_pixels {service.runner.lod_pixels:.2f}) by "
        + (f"{service.runner.render_workers} renderer processes" if service.runner.render_workers
           else "this process, one at a time"),
        f"access: {'a token on every request' if access.token else 'no token asked'}; web pages allowed: "
        f"{', '.join(access.allow_origins) or 'none'}"
        + (f"; zenoh config {z.config_file}" if z.config_file else ""),
        "noe serve: ready (Ctrl-C to stop)",
    ]
    print("\n".join(lines), file=sys.stderr, flush=True)
