"""Decode and encode times of the wire messages: msgspec (server/codec.py) against the hand-written codec it replaced.

    .venv/bin/python tests/bench/bench_codec.py                 # the replaced codec from git, 1 s a cell
    .venv/bin/python tests/bench/bench_codec.py --baseline REV --seconds 3

The baseline is ``server/messages.py`` at ``--baseline`` (the last commit with the hand-written
decoder), read with ``git show`` into a temporary module; both codecs decode the same payloads in
the same process, interleaved round by round: a plan request, a policy's single plan (the start
and 10 waypoints, 6 modes), a 100 m rollout reply (667 waypoints at 0.15 m with their attitudes,
the raw waypoints, the first plan's modes), and health. The figure per cell is the best of the
rounds, in microseconds a message; the ratio is old / new (above 1: msgspec is faster).
"""

from __future__ import annotations

import argparse
import functools
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

BASELINE = "c09eb9cbc6d520e37a1f4aefd3a2e47f15cdec3c"
"""The last commit of server/messages.py with the hand-written decoder."""


def load_baseline(rev: str) -> ModuleType:
    """``server/messages.py`` at ``rev`` as a module of its own."""
    source = subprocess.run(["git", "show", f"{rev}:server/messages.py"], cwd=ROOT, capture_output=True, text=True,
                            check=True).stdout
    path = Path(tempfile.mkdtemp(prefix="noe-bench-codec-")) / "messages_baseline.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location("messages_baseline", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def payloads() -> dict[str, tuple[str, bytes]]:
    """``{label: (message name, JSON or a list of bad JSON payloads)}``, made with the standard library so
    neither codec writes them."""
    rng = np.random.default_rng(0)

    def path(n: int, step: float) -> list[list[float]]:
        heading = np.cumsum(rng.normal(0.0, 0.02, n))
        xyz = np.cumsum(np.stack([np.cos(heading) * step, np.sin(heading) * step, rng.normal(0, 0.01, n)], 1), 0)
        return np.round(xyz + [500.0, 500.0, 40.0], 6).tolist()

    def quaternions(n: int) -> list[list[float]]:
        q = rng.normal(size=(n, 4))
        return np.round(q / np.linalg.norm(q, axis=1, keepdims=True), 6).tolist()

    def reply(waypoints: int, step: float, mode: str, plans: int) -> bytes:
        modes = [path(10, 10.0) for _ in range(6)]
        return json.dumps({
            "request_id": "3f2a9c1d7e0b", "planner": "ours", "feasible": True, "waypoints": path(waypoints, step),
            "length_m": 100.0, "mean_z_m": 40.2, "min_clearance_m": 6.1, "planning_time_s": 0.4, "reason": "",
            "mean_agl_m": 9.5, "quaternions_wxyz": quaternions(waypoints), "modes": modes,
            "mode_costs": rng.random(6).round(6).tolist(), "chosen_mode": 2, "render_ms": 40.1, "inference_ms": 9.2,
            "images": None, "server_id": "648aceb7f616", "exposure": None, "between_layers": True, "mode": mode,
            "guard": "map", "reached_goal": mode == "rollout", "plans": plans,
            "repairs": {"plans": plans, "plans_changed": 1, "waypoints_lifted": 3, "waypoints_lowered": 0,
                        "modes_switched": 0, "waypoints_dropped": 1, "mean_height_added_m": 0.4,
                        "max_height_added_m": 2.1, "max_height_removed_m": 0.0},
            "raw_waypoints": path(10 * plans, 10.0)}).encode()

    request = json.dumps({"planner": "ours", "start": {"x": 500.0, "y": 500.0, "z": 40.0},
                          "goal": {"x": 560.0, "y": 540.0}, "timeout_s": 10.0, "mode": "rollout", "guard": "map",
                          "observers": [{"x": 530.0, "y": 560.0, "height_m": 2.0}], "request_id": "run-1"}).encode()
    health = json.dumps({"version": "0.1.0", "planners": ["expert", "bc", "ours"], "missing": {},
                         "terrain_id": "9e86780631cfbebf", "terrain_size_m": [820.0, 820.0], "prefix": "noe",
                         "flights_active": 0, "uptime_s": 8.674, "preset": "lite",
                         "server_id": "648aceb7f616"}).encode()
    bad = [request.replace(b'"x": 500.0', b'"x": NaN'), request.replace(b'"timeout_s": 10.0', b'"timeout_s": 0'),
           request.replace(b'"mode"', b'"speed"'), request.replace(b'"ours"', b'"rrt"'), request[:100]]
    return {"plan request": ("PlanRequest", request), "bad plan requests (5 kinds)": ("PlanRequest", bad), "single plan reply (11 waypoints)": ("PlanReply", reply(11, 10.0, "single", 1)),
            "rollout reply (667 waypoints)": ("PlanReply", reply(667, 0.15, "rollout", 4)), "health": ("Health", health)}


def per_message_us(call, seconds: float) -> float:
    """CPU microseconds a call (this process's, so that other jobs on a loaded machine count less),
    from as many calls as fit in ``seconds`` of it."""
    n, t0 = 0, time.process_time()
    while (elapsed := time.process_time() - t0) < seconds:
        for _ in range(20):
            call()
        n += 20
    return elapsed / n * 1e6


def refuse_all(cls, bad: list[bytes], limit: int | None) -> None:
    """Decode every payload of ``bad``, each of which must be refused."""
    from terrains.errors import NoeError

    for payload in bad:
        try:
            cls.from_json(payload, max_bytes=limit)
        except NoeError:  # either codec's MessageError
            continue
        raise AssertionError(f"accepted: {payload[:80]!r}")


def measure(old: ModuleType, new: ModuleType, seconds: float, rounds: int) -> dict[str, dict[str, float]]:
    """``{label: {"old decode": µs, ...}}``, the best of ``rounds``, old and new interleaved in each."""
    cells: dict[str, dict[str, list[float]]] = {}
    for label, (name, payload) in payloads().items():
        old_type, new_type = getattr(old, name), getattr(new, name)
        limit = new.MAX_REQUEST_BYTES if name == "PlanRequest" else None  # as the server and a client decode
        row = cells.setdefault(label, {})
        for _ in range(rounds):
            for codec, cls in (("old", old_type), ("new", new_type)):
                if isinstance(payload, list):
                    cost = per_message_us(functools.partial(refuse_all, cls, payload, limit), seconds) / len(payload)
                    row.setdefault(f"{codec} decode", []).append(cost)
                    continue
                message = cls.from_json(payload)
                row.setdefault(f"{codec} decode", []).append(
                    per_message_us(functools.partial(cls.from_json, payload, max_bytes=limit), seconds))
                row.setdefault(f"{codec} encode", []).append(per_message_us(message.to_json, seconds))
        if not isinstance(payload, list):
            same = old_type.from_json(payload).to_dict()
            assert same == {k: v for k, v in new_type.from_json(payload).to_dict().items() if k != "api_version"}, label
    return {label: {what: min(values) for what, values in row.items()} for label, row in cells.items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline", default=BASELINE, help="git revision whose server/messages.py is the baseline")
    parser.add_argument("--seconds", type=float, default=1.0, help="time per cell and round")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    from server import messages as new

    old = load_baseline(args.baseline)
    load_start = os.getloadavg()
    rows = measure(old, new, args.seconds, args.rounds)
    load_end = os.getloadavg()
    print(f"## wire codec ({os.cpu_count()} cores, load average {load_start[0]:.1f} at start, {load_end[0]:.1f} at end; "
          f"baseline {args.baseline[:10]}; best of {args.rounds} rounds of {args.seconds:g} s)\n")
    print("| message | bytes | old decode µs | new decode µs | decode old/new | old encode µs | new encode µs | encode old/new |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for label, (_name, payload) in payloads().items():
        best = rows[label]
        size = sum(map(len, payload)) // len(payload) if isinstance(payload, list) else len(payload)
        encode = (f"{best['old encode']:.1f} | {best['new encode']:.1f} | {best['old encode'] / best['new encode']:.1f}x"
                  if "new encode" in best else "– | – | –")
        print(f"| {label} | {size:,} | {best['old decode']:.1f} | {best['new decode']:.1f} | "
              f"{best['old decode'] / best['new decode']:.1f}x | {encode} |")
    print("\n```json\n" + json.dumps(rows, indent=1) + "\n```")
    return 0


if __name__ == "__main__":
    sys.exit(main())
