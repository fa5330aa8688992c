"""A zenoh router from the eclipse-zenoh Python package, for where the ``eclipse/zenoh`` image cannot
be pulled (docker/compose.local.yaml builds it into the ``router`` image).

It takes zenohd's own flags (the subset docker/compose.yaml gives the router), so the router
service runs the same command whichever image it uses. The package's router mode is zenoh's Rust
router itself, linked into the wheel; what zenohd adds (plugins: REST, storages) noe does not use.

    python docker/zenoh_router.py --listen tcp/[::]:7447 --no-multicast-scouting
    python docker/zenoh_router.py -c router.json5     # zenoh's config file (TLS, access control); flags win
    python docker/zenoh_router.py --check tcp/127.0.0.1:7447   # exit 0 when a router answers there

It imports zenoh alone: the router image holds nothing else.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time

import zenoh


def config(mode: str, listen: list[str] | None, connect: list[str], multicast_scouting: bool,
           base: str | None = None) -> zenoh.Config:
    """A session configuration: zenoh's config file ``base`` if given, with the flags over it as
    zenohd puts them (``listen`` None: the file's, else tcp/[::]:7447; the listen endpoints are
    always explicit without a file, a default binds everything)."""
    conf = zenoh.Config.from_file(base) if base else zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    if listen is not None or not base:
        conf.insert_json5("listen/endpoints", json.dumps(listen or [DEFAULT_LISTEN]))
    if connect or not base:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if not multicast_scouting or not base:
        conf.insert_json5("scouting/multicast/enabled", json.dumps(multicast_scouting))
    return conf


DEFAULT_LISTEN = "tcp/[::]:7447"
"""zenohd's own default listen endpoint."""


def check(endpoint: str) -> int:
    """0 when a zenoh router accepts a client session at ``endpoint`` (the image's HEALTHCHECK)."""
    try:
        session = zenoh.open(config("client", [], [endpoint], False))
    except zenoh.ZError as exc:
        print(f"zenoh router: none answers at {endpoint}: {exc}", file=sys.stderr)
        return 1
    try:
        return 0 if session.info.routers_zid() else 1
    finally:
        session.close()


def serve(listen: list[str] | None, connect: list[str], multicast_scouting: bool, base: str | None = None) -> int:
    """Route until SIGTERM or SIGINT (handled explicitly: as PID 1, or started in the background,
    the defaults would ignore them)."""
    stopped: list[int] = []  # not a threading.Event: a handler that takes a lock deadlocks on a second signal

    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda number, _: stopped.append(number))
    try:
        session = zenoh.open(config("router", listen, connect, multicast_scouting, base))
    except zenoh.ZError as exc:
        print(f"zenoh router: cannot listen on {listen or base}: {exc}", file=sys.stderr)
        return 2
    print(f"zenoh router {session.info.zid()} listening on {', '.join(listen or [base or ''])}", file=sys.stderr,
          flush=True)
    try:
        while not stopped:
            time.sleep(0.5)
    finally:
        session.close()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="zenoh_router", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("-l", "--listen", action="append", help="endpoint to listen on (repeatable; default tcp/[::]:7447)")
    parser.add_argument("-e", "--connect", action="append", default=[], help="router or peer to connect to (repeatable)")
    parser.add_argument("--no-multicast-scouting", action="store_true", help="do not answer multicast scouting")
    parser.add_argument("-c", "--config", help="zenoh config file (JSON5) to start from; the flags given win")
    parser.add_argument("--check", metavar="ENDPOINT", help="exit 0 if a router answers at ENDPOINT, 1 if not")
    args = parser.parse_args(argv)
    if args.check:
        return check(args.check)
    return serve(args.listen, args.connect, not args.no_multicast_scouting, args.config)


if __name__ == "__main__":
    sys.exit(main())
