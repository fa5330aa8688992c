"""The tests' liveness waits: poll a condition until it holds or a generous limit passes.

A wait, never a timed assertion: the limit only keeps a broken run from hanging (the machines are
shared and their speed varies tenfold).
"""

from __future__ import annotations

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
