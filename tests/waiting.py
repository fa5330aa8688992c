"""The tests' one liveness wait: poll a condition until it holds or a generous limit passes.

A wait, never a timed assertion: the limit only keeps a broken run from hanging (the machines are
shared and their speed varies tenfold).
"""

from __future__ import annotations

import time
from collections.abc import Callable


def wait_for(predicate: Callable[[], object], timeout_s: float, what: str, interval_s: float = 0.25) -> None:
    """Return once ``predicate()`` is true; raise AssertionError naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(interval_s)
    raise AssertionError(f"gave up waiting for {what}")
