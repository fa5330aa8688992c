"""Request counts and latency percentiles per planner, for ``GET /metrics`` and the benchmark.

Latencies are kept in a bounded window (the last ``WINDOW`` requests per planner), so a long-
running server reports the recent picture in constant memory.
"""

from __future__ import annotations

import threading
from collections import deque
from typing import Any

import numpy as np

WINDOW = 2048
"""Latencies kept per planner for the percentiles."""


class Metrics:
    """Thread-safe counters; ``record`` is called once per finished request."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._ok: dict[str, int] = {}
        self._errors: dict[str, int] = {}
        self._latency_s: dict[str, deque[float]] = {}

    def record(self, planner: str, ok: bool, latency_s: float) -> None:
        with self._lock:
            counts = self._ok if ok else self._errors
            counts[planner] = counts.get(planner, 0) + 1
            self._latency_s.setdefault(planner, deque(maxlen=WINDOW)).append(latency_s)

    def snapshot(self) -> dict[str, dict[str, Any]]:
        """``{planner: {requests, errors, p50_ms, p90_ms, p99_ms}}`` (``"invalid"`` for unparsable requests)."""
        with self._lock:
            names = sorted(set(self._ok) | set(self._errors))
            out = {}
            for name in names:
                window = np.asarray(self._latency_s.get(name, ()), dtype=np.float64) * 1e3
                p50, p90, p99 = np.percentile(window, [50, 90, 99]) if len(window) else (0.0, 0.0, 0.0)
                out[name] = {
                    "requests": self._ok.get(name, 0) + self._errors.get(name, 0),
                    "errors": self._errors.get(name, 0),
                    "p50_ms": round(float(p50), 3),
                    "p90_ms": round(float(p90), 3),
                    "p99_ms": round(float(p99), 3),
                }
            return out

    def prometheus(self) -> str:
        """The snapshot in Prometheus' text exposition format."""
        lines = [
            "# HELP noe_plan_requests_total Plan requests answered, by planner and outcome.",
            "# TYPE noe_plan_requests_total counter",
        ]
        snap = self.snapshot()
        for name, row in snap.items():
            lines.append(f'noe_plan_requests_total{{planner="{name}",outcome="ok"}} {row["requests"] - row["errors"]}')
            lines.append(f'noe_plan_requests_total{{planner="{name}",outcome="error"}} {row["errors"]}')
        lines += [
            "# HELP noe_plan_latency_ms Plan latency percentiles over the recent window.",
            "# TYPE noe_plan_latency_ms gauge",
        ]
        for name, row in snap.items():
            for q in ("p50", "p90", "p99"):
                lines.append(f'noe_plan_latency_ms{{planner="{name}",quantile="0.{q[1:]}"}} {row[q + "_ms"]}')
        return "\n".join(lines) + "\n"
