"""``noe serve`` as a subprocess, for the benchmark scripts that measure it from outside.

    with ServeProcess(["--ours", "ours.onnx"], prefix="noebench") as server:
        NoeClient(server.endpoint, prefix="noebench").health()

The server gets free loopback ports for zenoh and HTTP, writes its stderr to a log file, and is
ready when it prints ``noe serve: ready``; leaving the block stops it with SIGTERM and records the
exit code (``kill`` if it does not stop within a minute).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from server.session import free_loopback_port  # noqa: E402


def noe_command(root: Path = ROOT) -> list[str]:
    noe = Path(sys.executable).parent / "noe"
    return [str(noe)] if noe.exists() else [sys.executable, str(root / "noe.py")]


BENCH_QUERIES_PER_CLIENT_S = 1e6
"""The per-client query rate of a benchmark's server: its clients are many threads of one host (one
HTTP client) measuring throughput, not a flood to shed; a baseline checkout, which may predate the
option, keeps its own defaults."""


class ServeProcess:
    """One ``noe serve`` with ``args`` under ``prefix`` on free ports, running the checkout at ``root``
    (this one by default; another, such as a worktree of ``main``, for a baseline in the same run)."""

    def __init__(self, args: list[str], prefix: str, ready_timeout_s: float = 600.0, root: Path = ROOT) -> None:
        self.prefix = prefix
        self.zenoh_port, self.http_port = free_loopback_port(), free_loopback_port()
        self.endpoint = f"tcp/127.0.0.1:{self.zenoh_port}"
        self._dir = tempfile.TemporaryDirectory(prefix="noe-serve-")
        self.log_path = Path(self._dir.name) / "serve.log"
        self.exit_code: int | None = None
        if root == ROOT and not any(a.startswith("--queries-per-client-s") for a in args):
            args = [*args, f"--queries-per-client-s={BENCH_QUERIES_PER_CLIENT_S:g}"]
        command = [*noe_command(root), "serve", "--listen", self.endpoint, "--http-port", str(self.http_port),
                   "--prefix", prefix, *args]
        with open(self.log_path, "w") as log:
            self.process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                            env={**os.environ, "PYTHONPATH": str(root)})
        deadline = time.monotonic() + ready_timeout_s
        while "noe serve: ready" not in self.log:
            if self.process.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise SystemExit(f"noe serve {' '.join(args)} did not get ready:\n{self.log}")
            time.sleep(0.5)

    @property
    def log(self) -> str:
        return self.log_path.read_text()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.http_port}"

    def stop(self) -> int:
        """SIGTERM, wait; the exit code (kill after a minute)."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(60)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self.exit_code = self.process.returncode
        return self.exit_code

    def __enter__(self) -> ServeProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        self.final_log = self.log
        self._dir.cleanup()
