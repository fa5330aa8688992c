"""``noe console`` and ``noe demo``: the viser page, alone or together with a planning server.

    noe console                                   # a client of `noe serve` on tcp/127.0.0.1:7447
    noe console --connect tcp/10.0.0.5:7447 --port 8081
    noe console --token-file token.txt            # send the server its token; the page asks for it too
    noe console --connect tls/noe.example.org:7447 --zenoh-config client.json5   # TLS (docs/deploying.md)
    noe demo                                      # serve (default terrain, shipped checkpoints) + console
    noe demo --terrain T.tif --port 8080 --http-port 8765
    noe demo --policy-backend torch               # the server runs the checkpoints on torch (default onnx)
    noe demo --token-file token.txt               # the server asks every request for it, the page too

Both run until Ctrl-C (or SIGTERM) and then close the page, the zenoh session and, for
``demo``, the server process.
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
import time
from pathlib import Path

from server.cli import BACKENDS, interrupt_on_signals, stop_on_signals

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""The planning server's zenoh endpoint (docs/CONVENTIONS.md, "The wire")."""

SERVER_START_TIMEOUT_S = 300.0
"""How long ``noe demo`` waits for its server to answer health: it loads the terrain, the
checkpoints and warms its renderers first, which takes a while on 2 shared cores."""

SERVER_STOP_TIMEOUT_S = 20.0
"""How long ``noe demo`` waits for its server to exit after SIGINT before killing it."""


def register(subparsers: argparse._SubParsersAction) -> None:
    console = subparsers.add_parser("console", help="the viser console, a client of `noe serve`")
    console.add_argument("--connect", default=DEFAULT_ENDPOINT, help=f"server's zenoh endpoint ({DEFAULT_ENDPOINT})")
    console.add_argument("--prefix", default="noe", help="server's key prefix (default noe)")
    console.add_argument("--token-file", help="the server's token (noe serve --token-file): sent with every "
                                              "query, and asked for by the page before it shows anything")
    console.add_argument("--zenoh-config", default="", metavar="FILE.json5",
                         help="zenoh config file (TLS, say) the session to the server starts from")
    _add_page_arguments(console)
    console.set_defaults(func=run_console)

    demo = subparsers.add_parser("demo", help="`noe serve` and the console together, on the embedded terrain")
    demo.add_argument("--endpoint", default=DEFAULT_ENDPOINT, help=f"zenoh endpoint the server listens on ({DEFAULT_ENDPOINT})")
    demo.add_argument("--http-port", type=int, default=8765, help="the server's HTTP port (default 8765)")
    demo.add_argument("--terrain", type=Path, default=None, help="terrain file (default: the embedded terrain)")
    demo.add_argument("--policy-backend", choices=BACKENDS, default="onnx",
                      help="what runs the server's policies: onnx (default, onnxruntime, no torch) or torch")
    demo.add_argument("--token-file", help="a bearer token (noe serve --token-file) the server asks every HTTP "
                                           "request and zenoh query for, and the page asks for before it shows anything")
    _add_page_arguments(demo)
    demo.set_defaults(func=run_demo)


def _add_page_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="address the page binds to (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=8080, help="the page's port (default 8080)")
    parser.add_argument("--expert-time-s", type=float, default=10.0,
                        help="expert planning budget per request from the page (default 10)")


def _check_port(port: int, what: str) -> None:
    from terrains.errors import NoeError

    if not 1 <= port < 65536:
        raise NoeError(f"{what} must be in 1..65535, got {port}")


def _serve_until_stopped(url: str, summary: str) -> None:
    """Print the URL (stdout) and a summary (stderr), then block until SIGINT or SIGTERM.

    The handlers are in place before the URL is printed: whoever reads it may stop us at once.
    """
    stop = stop_on_signals()
    print(summary, file=sys.stderr)
    print(url, flush=True)
    stop.wait()


def run_console(args: argparse.Namespace) -> int:
    from server.access import read_token

    from .app import NoeConsole

    interrupt_on_signals()
    _check_port(args.port, "--port")
    token = read_token(args.token_file) if args.token_file else None
    console = NoeConsole.connect(args.connect, args.prefix, host=args.host, port=args.port,
                                 expert_time_s=args.expert_time_s, token=token, zenoh_config=args.zenoh_config)
    asks = "; the page asks for the token (or open it with ?token=...)" if token else ""
    try:
        _serve_until_stopped(console.url, f"noe console: {console.url}  (server {args.connect}, planners "
                                          f"{', '.join(console.health.planners)}{asks}; Ctrl-C to stop)")
    finally:
        console.close()
    print("noe console: stopped", file=sys.stderr)
    return 0


def run_demo(args: argparse.Namespace) -> int:
    from server.access import read_token

    from .app import NoeConsole

    interrupt_on_signals()
    _check_port(args.port, "--port")
    _check_port(args.http_port, "--http-port")
    token = read_token(args.token_file) if args.token_file else None
    server = start_server(args.endpoint, args.http_port, args.terrain, args.policy_backend, args.token_file)
    console = None
    try:
        wait_until_healthy(server, args.http_port, token)
        console = NoeConsole.connect(args.endpoint, host=args.host, port=args.port,
                                     expert_time_s=args.expert_time_s, token=token)
        asks = "; server and page ask for the token" if token else ""
        _serve_until_stopped(console.url, f"noe demo: open {console.url}  (planners "
                                          f"{', '.join(console.health.planners)}; server HTTP on "
                                          f"127.0.0.1:{args.http_port}{asks}; Ctrl-C to stop)")
    finally:
        if console is not None:
            console.close()
        stop_server(server)
    print("noe demo: stopped", file=sys.stderr)
    return 0


def start_server(endpoint: str, http_port: int, terrain: Path | None, policy_backend: str = "onnx",
                 token_file: str | None = None) -> subprocess.Popen:
    """``noe serve`` as a child process, listening on ``endpoint`` (asking for the token in ``token_file``).

    Its stdout goes to our stderr (our stdout carries only the URL). On Linux the child also gets
    SIGTERM if the demo dies without cleaning up (SIGKILL), so no server is left orphaned.
    """
    command = [sys.executable, "-m", "noe", "serve", "--listen", endpoint, "--http-port", str(http_port),
               "--policy-backend", policy_backend]
    if terrain is not None:
        command += ["--terrain", str(terrain)]
    if token_file is not None:
        command += ["--token-file", token_file]
    return subprocess.Popen(command, stdout=2, preexec_fn=_die_with_parent if sys.platform == "linux" else None)


def _die_with_parent() -> None:
    """In the child, before exec: ask Linux for SIGTERM when the parent exits (PR_SET_PDEATHSIG)."""
    import ctypes

    ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)


def wait_until_healthy(server: subprocess.Popen, http_port: int, token: str | None = None) -> None:
    """Poll the server's ``GET /healthz`` (with ``token``) until it answers, with a spinner; fail if it exits."""
    import urllib.error
    import urllib.request

    from rich.console import Console

    from terrains.errors import NoeError

    headers = {"Authorization": f"Bearer {token}"} if token else {}
    deadline = time.monotonic() + SERVER_START_TIMEOUT_S
    with Console(stderr=True).status("noe demo: waiting for the planning server…"):
        while time.monotonic() < deadline:
            if server.poll() is not None:
                raise NoeError(f"the planning server exited with status {server.returncode} before it was healthy")
            try:
                with urllib.request.urlopen(urllib.request.Request(f"http://127.0.0.1:{http_port}/healthz",
                                                                   headers=headers), timeout=2.0) as response:
                    if response.status == 200:
                        return
            except (urllib.error.URLError, OSError):
                pass
            time.sleep(0.5)
    raise NoeError(f"the planning server was not healthy within {SERVER_START_TIMEOUT_S:.0f} s")


def stop_server(server: subprocess.Popen) -> None:
    """SIGINT (a clean shutdown), then SIGKILL if it does not exit in time."""
    if server.poll() is None:
        server.send_signal(signal.SIGINT)
        try:
            server.wait(SERVER_STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            server.kill()
            server.wait()
