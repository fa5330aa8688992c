"""The tests' liveness waits: poll a condition until it holds or a generous limit passes.

A wait, never a timed assertion: the limit only keeps a broken run from hanging (the machines are
shared and their speed varies tenfold).
"""

from __future__ import annotations

import threading
import time
import urllib.request
from collections.abc import Callable


def wait_for(predicate: Callable[[], object], timeout_s: float, what: str, interval_s: float = 0.25) -> None:
    """Return once ``predicate()`` is true; raise AssertionError naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(interval_s)
    raise AssertionError(f"gave up waiting for {what}")


def healthy(port: int) -> bool:
    """Whether a planning server's HTTP ``/healthz`` on this loopback port answers 200 (for ``wait_for``)."""
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=1.0) as r:
            return r.status == 200
    except OSError:
        return False


def in_background(call: Callable[..., object], *args: object) -> tuple[threading.Thread, dict]:
    """Start ``call(*args)`` on a daemon thread; the dict gets its ``value`` or its ``error``."""
    out: dict = {}

    def run() -> None:
        try:
            out["value"] = call(*args)
        except Exception as exc:  # noqa: BLE001 (the test looks at it)
            out["error"] = exc

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread, out
