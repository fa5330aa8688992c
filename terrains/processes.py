"""Worker processes seen from their parent: whether one has ended, and why, in words for a log line.

The render pool (:mod:`terrains.render_pool`) and the server's expert pool both keep their own
processes, so that one dead or hung worker can be replaced without breaking the rest.
"""

from __future__ import annotations

import signal
from multiprocessing.connection import wait
from typing import Any


def has_ended(process: Any) -> bool:
    """Whether ``process`` has ended (its sentinel says so even before it can be reaped)."""
    return bool(wait([process.sentinel], timeout=0))


def exit_reason(process: Any) -> str:
    """``killed by SIGKILL``, ``exit code 1`` or ``still running``."""
    code = process.exitcode
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"
