"""Fuzzer of the planning server: malformed requests over zenoh and HTTP, against a real ``noe serve``.

    .venv/bin/python tests/bench/fuzz_server.py                          # 10,000 over zenoh, 2,000 over HTTP
    .venv/bin/python tests/bench/fuzz_server.py --zenoh 500 --http 200   # quicker
    .venv/bin/python tests/bench/fuzz_server.py --serve-arg=--render-workers=0   # another configuration

Starts ``noe serve`` (embedded terrain, shipped checkpoints) as a subprocess with its stderr in a
log, sends every case from ``--clients`` threads, then checks that the server is healthy (health
answers, a valid plan succeeds), stops it with SIGTERM and reads the log. Every case is one of:

- random bytes; truncated JSON; arrays or objects nested 17 to 30,000 deep, at the top or in a
  field; the wrong JSON type at the top or for any field; NaN, +-Infinity, +-1e308, 1e999 and
  integers of 400 and 5,000 digits for any number; huge strings (a 60 KB planner or key, a body
  over 64 KB); a missing or an unknown field; a start or goal off the map, under the terrain or
  above the ceiling; start = goal; timeouts, seeds, rates, speeds and time scales out of bounds;
  observers off the map, under the terrain, blind, too many, of the wrong type;
- a valid policy plan (and over zenoh a valid flight), so that the server does real work while
  being fuzzed;
- over HTTP also broken HTTP: a request line that is not HTTP, Content-Length not an integer or
  negative, an unknown method or route, a body shorter than announced (the client then closes).

A case passes when its reply is what it deserves: 200 for a valid one, a 4xx error for a bad one
(503 and 504 count as served: a full flight table, a plan that timed out under load), no reply
only where the client closed. The report counts, per kind: answered as expected, internal
errors (500, ``internal error``), lost (no reply), and the log's tracebacks. Targets: 0 lost,
0 internal errors, 0 tracebacks, healthy after.

``cases(...)`` is also what ``tests/server/test_fuzz.py`` runs, a few hundred at a time.
"""

from __future__ import annotations

import argparse
import collections
import concurrent.futures as cf
import json
import os
import socket
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MUJOCO_GL", "egl")

NUMBER = "__NUMBER__"
"""Placeholder in a request dict for a raw JSON number token (NaN, 1e999, 5000 digits...)."""
BAD_NUMBERS = ("NaN", "Infinity", "-Infinity", "1e308", "-1e308", "1e999", "9" * 400, "9" * 5000)


@dataclass(frozen=True)
class Terrain:
    """What the fuzzer knows of the served map to make points off it, under it and above it."""

    size_m: tuple[float, float]
    z_min: float
    ceiling_m: float
    elevation: object
    """``(x, y) -> metres``, the map's bilinear height."""


@dataclass(frozen=True)
class Case:
    """One request to send."""

    kind: str
    """Which family of malformed (or valid) input it is."""
    key: str
    """``plan`` or ``fly`` (zenoh); HTTP sends every ``plan`` case as ``POST /plan``."""
    payload: bytes | None
    """The body; ``None``: no payload at all."""
    valid: bool
    """Whether the server should do the work (200) rather than refuse it (4xx)."""
    raw_http: bytes | None = None
    """HTTP only: the whole request as bytes (for broken HTTP); ``None``: a normal POST of ``payload``."""
    expect_close: bool = False
    """HTTP only: the client closes before a reply can come (a short body), so none is expected."""


# -- valid requests and field paths ---------------------------------------------------------------


def _pair(rng: np.random.Generator, terrain: Terrain) -> tuple[list[float], list[float]]:
    sx, sy = terrain.size_m
    start = rng.uniform(0.15, 0.85, 2) * (sx, sy)
    angle, dist = rng.uniform(-np.pi, np.pi), rng.uniform(20.0, 100.0)
    goal = np.clip(start + dist * np.array([np.cos(angle), np.sin(angle)]), 1.0, (sx - 1, sy - 1))
    return [round(float(v), 3) for v in start], [round(float(v), 3) for v in goal]


def valid_plan(rng: np.random.Generator, terrain: Terrain, planner: str | None = None) -> dict:
    start, goal = _pair(rng, terrain)
    request: dict = {"planner": planner or str(rng.choice(["bc", "ours"])), "start": {"x": start[0], "y": start[1]},
                     "goal": {"x": goal[0], "y": goal[1]}}
    if rng.random() < 0.2:
        request["include_images"] = True
    if rng.random() < 0.2:
        request["timeout_s"] = float(rng.uniform(5.0, 30.0))
    if rng.random() < 0.2:
        request["start"]["z"] = round(float(terrain.elevation(*start)) + float(rng.uniform(3.0, 20.0)), 3)
    return request


def valid_flight(rng: np.random.Generator, terrain: Terrain) -> dict:
    request = valid_plan(rng, terrain)
    request.pop("include_images", None)
    return {**request, "time_scale": 100.0, "rate_hz": 10.0}


NUMBER_FIELDS = ("start.x", "start.y", "start.z", "start.yaw", "goal.x", "goal.y", "goal.z", "timeout_s", "seed")
FLIGHT_NUMBER_FIELDS = ("start.x", "goal.y", "speed_mps", "rate_hz", "time_scale", "timeout_s")
REQUIRED = ("planner", "start", "goal", "start.x", "start.y", "goal.x", "goal.y")
WRONG_TYPES = {
    "planner": [1, None, [], {}, True, "rrt", "OURS"],
    "start": [1, "start", [], None, [1, 2]],
    "goal": [2.5, "goal", [], None, True],
    "number": ["1", [], {}, True, False, "NaN", [1.0]],
    "include_images": [1, "true", None, 0, []],
    "seed": [1.5, "1", True, None, 1e3],
}


def _set(request: dict, path: str, value: object) -> None:
    *parents, leaf = path.split(".")
    node = request
    for name in parents:
        node = node[name]
    node[leaf] = value


def _delete(request: dict, path: str) -> None:
    *parents, leaf = path.split(".")
    node = request
    for name in parents:
        node = node[name]
    node.pop(leaf, None)


def _dump(request: dict | list | object, number: str | None = None) -> bytes:
    text = json.dumps(request)
    if number is not None:
        text = text.replace(json.dumps(NUMBER), number)
    return text.encode()


# -- the malformed families -------------------------------------------------------------------------


def _random_bytes(rng, terrain) -> bytes:
    size = int(rng.choice([0, 1, 2, 8, 64, 512, 4096, 70_000], p=[0.05, 0.1, 0.1, 0.2, 0.25, 0.15, 0.1, 0.05]))
    return rng.bytes(size)


def _truncated(rng, terrain) -> bytes:
    text = _dump(valid_plan(rng, terrain))
    return text[: int(rng.integers(1, len(text)))]


def _nested(rng, terrain) -> bytes:
    depth = int(rng.choice([17, 40, 999, 1500, 30_000]))
    opener, closer = (b"[", b"]") if rng.random() < 0.6 else (b'{"a":', b"}")
    if opener == b'{"a":':
        depth = min(depth, 12_000)
    inner = opener * depth + b"1" + closer * depth if rng.random() < 0.7 else opener * depth
    if rng.random() < 0.5:
        return inner
    field = str(rng.choice(["start", "goal", "planner", "timeout_s", "extra"]))
    request = valid_plan(rng, terrain)
    request[field] = NUMBER
    return _dump(request, inner.decode())


def _wrong_top(rng, terrain) -> bytes:
    return str(rng.choice(["[]", '"plan"', "123", "null", "true", "[{}]", '[{"planner": "ours"}]', "{}"])).encode()


def _wrong_type(rng, terrain) -> bytes:
    request = valid_plan(rng, terrain)
    field = str(rng.choice(["planner", "start", "goal", "include_images", "seed", *NUMBER_FIELDS[:7]]))
    choices = WRONG_TYPES.get(field, WRONG_TYPES["number"])
    _set(request, field, choices[int(rng.integers(len(choices)))])
    return _dump(request)


def _bad_number(rng, terrain) -> bytes:
    request = valid_plan(rng, terrain)
    _set(request, str(rng.choice(NUMBER_FIELDS)), NUMBER)
    return _dump(request, str(rng.choice(BAD_NUMBERS)))


def _huge_string(rng, terrain) -> bytes:
    request = valid_plan(rng, terrain)
    what = rng.integers(3)
    if what == 0:
        request["planner"] = "x" * 60_000
    elif what == 1:
        request["k" * 60_000] = 1
    else:
        request["start"]["x"] = "9" * 70_000  # over the size limit
    return _dump(request)


def _missing(rng, terrain) -> bytes:
    request = valid_plan(rng, terrain)
    _delete(request, str(rng.choice(REQUIRED)))
    return _dump(request)


def _unknown(rng, terrain) -> bytes:
    request = valid_plan(rng, terrain)
    where = request if rng.random() < 0.5 else request[str(rng.choice(["start", "goal"]))]
    where[str(rng.choice(["speed", "Z", "yaw_deg", "", "\u00e9\u00e9", "__proto__"]))] = 1
    return _dump(request)


def _off_map(rng, terrain) -> bytes:
    request = valid_plan(rng, terrain)
    sx, sy = terrain.size_m
    point, axis = str(rng.choice(["start", "goal"])), int(rng.integers(2))
    size = (sx, sy)[axis]
    value = float(-rng.uniform(0.01, 1e6)) if rng.random() < 0.5 else float(size + rng.uniform(0.01, 1e6))
    request[point]["xy"[axis]] = value
    return _dump(request)


def _under_terrain(rng, terrain) -> bytes:
    request = valid_plan(rng, terrain)
    point = request[str(rng.choice(["start", "goal"]))]
    ground = float(terrain.elevation(point["x"], point["y"]))
    point["z"] = ground - float(rng.choice([0.05, 1.0, 50.0, 1e4]))
    return _dump(request)


def _above_ceiling(rng, terrain) -> bytes:
    request = valid_plan(rng, terrain)
    request[str(rng.choice(["start", "goal"]))]["z"] = terrain.ceiling_m + float(rng.uniform(1.0, 1e6))
    return _dump(request)


def _same_point(rng, terrain) -> bytes:
    request = valid_plan(rng, terrain)
    request["goal"] = {"x": request["start"]["x"] + float(rng.uniform(-1.0, 1.0)), "y": request["start"]["y"]}
    return _dump(request)


def _out_of_bounds(rng, terrain) -> bytes:
    request = valid_plan(rng, terrain, planner=str(rng.choice(["expert", "bc", "ours"])))
    field, value = [("timeout_s", 0.0), ("timeout_s", -1.0), ("timeout_s", 601.0), ("timeout_s", 1e300),
                    ("seed", -1), ("seed", 2**31), ("seed", 10**30), ("start.yaw", 7.0), ("start.yaw", -1e9)][
        int(rng.integers(9))]
    _set(request, field, value)
    return _dump(request)


def _bad_flight(rng, terrain) -> bytes:
    request = valid_flight(rng, terrain)
    field = str(rng.choice(FLIGHT_NUMBER_FIELDS))
    value = [0.0, -1.0, 1e308, 601.0, "fast", None if field in ("rate_hz", "time_scale") else -5.0][int(rng.integers(6))]
    if field in ("start.x", "goal.y"):
        value = -10.0
    _set(request, field, value)
    return _dump(request)


def _bad_observers(rng, terrain) -> bytes:
    request = valid_plan(rng, terrain)
    sx, sy = terrain.size_m
    good = {"x": round(float(rng.uniform(0, sx)), 2), "y": round(float(rng.uniform(0, sy)), 2)}
    bad = [[{**good, "x": -5.0}], [{**good, "height_m": -2.0}], [{**good, "range_m": 0.0}], [good] * 17,
           [{**good, "height_m": NUMBER}], [{"x": good["x"]}], [{**good, "eye": 1}], {"x": 1}, [1, 2], "all"]
    request["observers"] = bad[int(rng.integers(len(bad)))]
    return _dump(request, str(rng.choice(BAD_NUMBERS)))


MALFORMED = {
    "random bytes": _random_bytes, "truncated JSON": _truncated, "deeply nested": _nested,
    "wrong top-level type": _wrong_top, "wrong field type": _wrong_type, "NaN / inf / 1e308 / huge int": _bad_number,
    "huge string": _huge_string, "missing field": _missing, "unknown field": _unknown, "off the map": _off_map,
    "under the terrain": _under_terrain, "above the ceiling": _above_ceiling, "start = goal": _same_point,
    "timeout / seed / yaw out of bounds": _out_of_bounds, "bad observers": _bad_observers,
}


def cases(n: int, terrain: Terrain, *, seed: int = 0, fly_share: float = 0.1, valid_share: float = 0.1,
          http: bool = False) -> list[Case]:
    """``n`` cases: ``valid_share`` valid plans (and flights), ``fly_share`` on ``fly``, the rest
    spread over every malformed family (and over HTTP, broken HTTP), in a random order."""
    rng = np.random.default_rng(seed)
    out = []
    families = list(MALFORMED.items())
    broken = 0
    for i in range(n):
        r = rng.random()
        if http and r > 0.85:
            out.append(_broken_http(rng, terrain, broken % BROKEN_HTTP_KINDS))
            broken += 1
        elif r < valid_share:
            out.append(Case("valid plan", "plan", _dump(valid_plan(rng, terrain)), True))
        elif not http and r < valid_share + fly_share:
            if rng.random() < 0.1:
                out.append(Case("valid flight", "fly", _dump(valid_flight(rng, terrain)), True))
            elif rng.random() < 0.5:
                out.append(Case("bad flight", "fly", _bad_flight(rng, terrain), False))
            else:
                name, make = families[i % len(families)]
                out.append(Case(f"flight: {name}", "fly", make(rng, terrain), False))
        else:
            name, make = families[int(rng.integers(len(families)))]
            payload = make(rng, terrain)
            out.append(Case(name, "plan", None if not payload and rng.random() < 0.5 else payload, False))
    return out


BROKEN_HTTP_KINDS = 7


def _broken_http(rng: np.random.Generator, terrain: Terrain, what: int) -> Case:
    body = _dump(valid_plan(rng, terrain))
    if what == 0:
        word = bytes(rng.integers(33, 127, int(rng.integers(1, 200)), dtype=np.uint8))
        return Case("broken HTTP: request line", "plan", None, False, raw_http=word + b"\r\n\r\n")
    if what == 1:
        length = str(rng.choice(["abc", "1e3", "0x10", " ", "12abc"])).encode()
        return Case("broken HTTP: Content-Length", "plan", None, False,
                    raw_http=b"POST /plan HTTP/1.1\r\nContent-Length: " + length + b"\r\n\r\n" + body)
    if what == 2:
        return Case("broken HTTP: negative length", "plan", None, False,
                    raw_http=b"POST /plan HTTP/1.1\r\nContent-Length: -5\r\n\r\n")
    if what == 3:
        method = str(rng.choice(["DELETE", "PUT", "PATCH", "BREW"])).encode()
        return Case("broken HTTP: method", "plan", None, False, raw_http=method + b" /plan HTTP/1.1\r\n\r\n")
    if what == 4:
        path = str(rng.choice(["/", "/planx", "/plan/../x", "/" + "a" * 5000])).encode()
        return Case("broken HTTP: route", "plan", None, False,
                    raw_http=b"POST " + path + b" HTTP/1.1\r\nContent-Length: 2\r\n\r\n{}")
    if what == 5:
        return Case("broken HTTP: version", "plan", None, False, raw_http=b"POST /plan HTTP/7.1\r\n\r\n")
    cut = body[: len(body) // 2]
    return Case("broken HTTP: short body", "plan", None, False, expect_close=True,
                raw_http=b"POST /plan HTTP/1.1\r\nContent-Length: " + str(len(body)).encode() + b"\r\n\r\n" + cut)


# -- sending ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Outcome:
    """What came back for one case."""

    status: int
    """200, the HTTP status, zenoh's error mapped to 400 / 500 / 503 / 504; 0: no reply."""
    text: str
    """The error message, if any."""


def classify(case: Case, outcome: Outcome) -> str:
    """``expected``, ``internal``, ``lost``, ``served`` (503/504) or ``wrong`` (a valid case refused
    with 4xx, or a bad one answered 200)."""
    if outcome.status == 0:
        return "expected" if case.expect_close else "lost"
    if outcome.status >= 500 and (outcome.status == 500 or outcome.text.startswith("internal error")):
        return "internal"
    if outcome.status in (503, 504):
        return "served"
    if case.valid:
        return "expected" if outcome.status == 200 else "wrong"
    refused = 400 <= outcome.status < 500 or outcome.status in (501, 505)  # unknown method, HTTP version
    return "expected" if refused else "wrong"


def zenoh_send(session, prefix: str, case: Case, timeout_s: float = 60.0) -> Outcome:
    """One case from ``session``, which says who it is (its source id), as ``NoeClient`` does: each
    client thread is a client of its own for the server's per-client limits (``server.clients``)."""
    import zenoh

    replies = list(session.get(f"{prefix}/{case.key}", payload=case.payload, timeout=timeout_s,
                               source_info=zenoh.SourceInfo(session.id, 0)))
    if not replies:
        return Outcome(0, "no reply")
    reply = replies[0]
    if reply.ok is not None:
        return Outcome(200, "")
    raw = reply.err.payload.to_bytes()
    try:
        error = json.loads(raw)["error"]
    except (ValueError, KeyError, TypeError):
        return Outcome(0 if raw.strip().lower() == b"timeout" else 500, raw.decode(errors="replace"))
    return Outcome(500 if error.startswith("internal error") else _zenoh_status(error), error)


def _zenoh_status(error: str) -> int:
    if "timed out" in error:
        return 504
    if "is not available" in error or "vehicles are flying" in error or "renderer process" in error:
        return 503
    return 400


def http_send(host: str, port: int, case: Case, timeout_s: float = 60.0) -> Outcome:
    raw = case.raw_http
    if raw is None:
        body = case.payload or b""
        raw = (b"POST /plan HTTP/1.1\r\nHost: fuzz\r\nContent-Type: application/json\r\nContent-Length: "
               + str(len(body)).encode() + b"\r\nConnection: close\r\n\r\n" + body)
    with socket.create_connection((host, port), timeout=timeout_s) as sock:
        try:
            sock.sendall(raw)
            if case.expect_close:
                sock.shutdown(socket.SHUT_WR)
            data = _read_reply(sock)
        except OSError as exc:  # reset: the server closed on us
            return Outcome(0, str(exc))
    if not data:
        return Outcome(0, "connection closed without a reply")
    head, _, body = data.partition(b"\r\n\r\n")
    try:
        status = int(head.split(b" ", 2)[1])
    except (IndexError, ValueError):
        return Outcome(500, f"not an HTTP reply: {head[:80]!r}")
    try:
        text = json.loads(body).get("error", "") if status != 200 else ""
    except ValueError:
        return Outcome(500, f"reply body is not JSON: {body[:80]!r}")
    return Outcome(status, text)


def _read_reply(sock: socket.socket) -> bytes:
    chunks = []
    while True:
        data = sock.recv(65536)
        if not data:
            return b"".join(chunks)
        chunks.append(data)
        head, sep, body = b"".join(chunks).partition(b"\r\n\r\n")
        if sep:
            length = next((int(line.split(b":", 1)[1]) for line in head.split(b"\r\n")[1:]
                           if line.lower().startswith(b"content-length:")), None)
            if length is not None and len(body) >= length:
                return b"".join(chunks)


def run_cases(send, all_cases: list[Case], clients: int, progress: str = "") -> list[tuple[Case, Outcome]]:
    """Send every case from ``clients`` threads; ``send(thread_index, case)``."""
    results: list[tuple[Case, Outcome]] = []
    lock = threading.Lock()
    todo = list(reversed(all_cases))

    def worker(index: int) -> None:
        while True:
            with lock:
                if not todo:
                    return
                case = todo.pop()
            try:
                outcome = send(index, case)
            except Exception as exc:  # noqa: BLE001 (a client-side failure is a lost request)
                outcome = Outcome(0, f"{type(exc).__name__}: {exc}")
            with lock:
                results.append((case, outcome))
                if progress and len(results) % 1000 == 0:
                    print(f"  {progress}: {len(results)} / {len(all_cases)}", file=sys.stderr, flush=True)

    with cf.ThreadPoolExecutor(clients) as pool:
        list(pool.map(worker, range(clients)))
    return results


def summary(results: list[tuple[Case, Outcome]]) -> dict[str, dict[str, int]]:
    """``{kind: {cases, expected, served, wrong, internal, lost}}``."""
    table: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    for case, outcome in results:
        table[case.kind]["cases"] += 1
        table[case.kind][classify(case, outcome)] += 1
    return {kind: {k: row[k] for k in ("cases", "expected", "served", "wrong", "internal", "lost")}
            for kind, row in sorted(table.items())}


def terrain_of(emap, max_clearance_m: float) -> Terrain:
    from server.resolve import CEILING_LAYERS

    return Terrain(tuple(map(float, emap.size_m)), float(emap.z_min), float(emap.z_max) + CEILING_LAYERS * max_clearance_m,
                   lambda x, y: float(emap.elevation(x, y)))


# -- the run against noe serve ------------------------------------------------------------------------


def healthy(session, http_port: int, terrain: Terrain) -> dict[str, bool]:
    """Health over both transports and one valid plan over each, after the fuzzing."""
    from server.messages import Health, PlanReply

    rng = np.random.default_rng(123)
    plan = Case("valid plan", "plan", _dump(valid_plan(rng, terrain, "ours")), True)
    replies = list(session.get("noefuzz/health", timeout=10.0))
    zenoh_health = bool(replies) and replies[0].ok is not None and bool(Health.from_json(replies[0].ok.payload.to_bytes()).planners)
    replies = list(session.get("noefuzz/plan", payload=plan.payload, timeout=60.0))
    zenoh_plan = bool(replies) and replies[0].ok is not None and PlanReply.from_json(replies[0].ok.payload.to_bytes()).feasible
    http_plan = http_send("127.0.0.1", http_port, plan).status == 200
    health_case = Case("health", "plan", None, True, raw_http=b"GET /healthz HTTP/1.1\r\nConnection: close\r\n\r\n")
    http_health = http_send("127.0.0.1", http_port, health_case).status == 200
    return {"zenoh health": zenoh_health, "zenoh plan": zenoh_plan, "http health": http_health, "http plan": http_plan}


def report(name: str, rows: dict[str, dict[str, int]], wall_s: float) -> dict[str, int]:
    total = collections.Counter()
    for row in rows.values():
        total.update(row)
    print(f"\n### {name}: {total['cases']} requests in {wall_s:.1f} s\n")
    keys = ("cases", "expected", "served", "wrong", "internal", "lost")
    print("| kind | " + " | ".join(keys) + " |")
    print("| --- | " + " | ".join("---:" for _ in keys) + " |")
    for kind, row in rows.items():
        print(f"| {kind} | " + " | ".join(str(row[k]) for k in keys) + " |")
    print("| **all** | " + " | ".join(f"**{total[k]}**" for k in keys) + " |")
    return dict(total)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--zenoh", type=int, default=10_000, help="requests over zenoh")
    parser.add_argument("--http", type=int, default=2_000, help="requests over HTTP")
    parser.add_argument("--clients", type=int, default=8, help="client threads")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--serve-arg", action="append", default=[], help="passed on to noe serve (repeatable)")
    args = parser.parse_args()
    from serve_process import ServeProcess

    from models.config import PRESETS
    from server.session import ZenohSettings
    from terrains import default_terrain

    terrain = terrain_of(default_terrain(), PRESETS["lite"].expert.max_clearance_m)
    load_start = os.getloadavg()
    with ServeProcess(args.serve_arg, "noefuzz") as server:
        http_port = server.http_port
        sessions = [ZenohSettings(mode="client", listen=(), connect=(server.endpoint,)).open()
                    for _ in range(args.clients)]
        try:
            t0 = time.perf_counter()
            zen = run_cases(lambda i, c: zenoh_send(sessions[i], "noefuzz", c),
                            cases(args.zenoh, terrain, seed=args.seed), args.clients, "zenoh")
            t1 = time.perf_counter()
            web = run_cases(lambda _i, c: http_send("127.0.0.1", http_port, c),
                            cases(args.http, terrain, seed=args.seed + 1, http=True), args.clients, "http")
            t2 = time.perf_counter()
            health = healthy(sessions[0], http_port, terrain)
        finally:
            for session in sessions:
                session.close()
            code = server.stop()
        log = server.log
    load_end = os.getloadavg()
    print(f"## noe serve fuzz ({os.cpu_count()} cores, load average {load_start[0]:.1f} at start, "
          f"{load_end[0]:.1f} at end; serve args {args.serve_arg or 'default'})")
    totals = {"zenoh": report("zenoh", summary(zen), t1 - t0), "http": report("HTTP", summary(web), t2 - t1)}
    tracebacks = log.count("Traceback")
    internal_lines = [line for line in log.splitlines() if "internal error" in line]
    print(f"\nHealthy after: {health}; noe serve exited with {code} after SIGTERM; tracebacks in its log: "
          f"{tracebacks}; internal-error lines: {len(internal_lines)}")
    for line in internal_lines[:10]:
        print(f"    {line}")
    if tracebacks:
        print("\n```\n" + log[-4000:] + "\n```")
    failed = (any(t["lost"] or t["internal"] or t["wrong"] for t in totals.values()) or tracebacks
              or not all(health.values()) or code != 0)
    print("\n```json\n" + json.dumps({"totals": totals, "healthy": health, "tracebacks": tracebacks,
                                      "exit_code": code}, indent=1) + "\n```")
    print(f"\nresult: {'FAIL' if failed else 'PASS'}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
