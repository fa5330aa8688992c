"""Benchmark: 4 honest HTTP clients, alone and beside a slowloris of 200 connections.

    .venv/bin/python tests/bench/bench_http_slowloris.py                 # 40 s per phase
    .venv/bin/python tests/bench/bench_http_slowloris.py --seconds 10 --slow 200

A real server (``PlanningService`` on the embedded terrain with the shipped checkpoints, and the
HTTP adapter with its default limits) in this process. Each honest client loops ``GET /healthz``
then ``POST /plan`` (``ours``, one plan, random pairs 50-100 m apart) on a new connection each; the hostile one
holds ``--slow`` connections that each send a request head one byte at a time (every 0.2 s) and
never finish it, opening a new one whenever the server closes one. The same run measures the
honest clients alone first (the baseline) and then beside the slowloris.

Prints per phase: honest requests, lost (an error or no answer), plan p50, health p50 and max,
the slow connections the server closed, and the ratio of the plan p50s, with the load average.
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
import threading
import time
import urllib.request

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from server.clients import QUERIES_PER_CLIENT_S  # noqa: E402
from server.http_transport import HttpServer  # noqa: E402
from server.service import SHIPPED_CHECKPOINTS, PlanningService  # noqa: E402
from server.session import ServiceOptions  # noqa: E402
from terrains import default_terrain  # noqa: E402

HEAD = b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n"


def four_hosts() -> ServiceOptions:
    """The defaults, with the query rate of 4 hosts: the 4 honest clients stand for 4 hosts, and from
    one they send about 52 requests a second together (health then a plan, back to back), over one
    host's rate (``server.clients.QUERIES_PER_CLIENT_S``); the slow connections never reach it."""
    return ServiceOptions(queries_per_client_s=4 * QUERIES_PER_CLIENT_S)


def pair(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A start in the map's inner square and a goal 50-100 m from it there, as the other benches draw."""
    while True:
        start = rng.uniform(100, 700, 2)
        angle, dist = rng.uniform(-np.pi, np.pi), rng.uniform(50, 100)
        goal = start + dist * np.array([np.cos(angle), np.sin(angle)])
        if np.all((100 <= goal) & (goal <= 700)):
            return start, goal


def honest(url: str, seconds: float, seed: int, out: dict[str, list[float]]) -> None:
    rng = np.random.default_rng(seed)
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        for route in ("healthz", "plan"):
            body = None
            if route == "plan":
                (x0, y0), (x1, y1) = pair(rng)
                body = (f'{{"planner": "ours", "mode": "single", "start": {{"x": {x0:.1f}, "y": {y0:.1f}}}, '
                        f'"goal": {{"x": {x1:.1f}, "y": {y1:.1f}}}}}').encode()
            t0 = time.perf_counter()
            try:
                with urllib.request.urlopen(urllib.request.Request(f"{url}/{route}", data=body), timeout=60) as r:
                    r.read()
                    ok = r.status == 200
            except OSError:
                ok = False
            out[route if ok else "lost"].append(time.perf_counter() - t0)


def slowloris(port: int, count: int, stop: threading.Event, closed: list[int]) -> None:
    def connect() -> tuple[socket.socket, int]:
        return socket.create_connection(("127.0.0.1", port)), 0

    held = [connect() for _ in range(count)]
    while not stop.wait(0.2):
        for i, (sock, sent) in enumerate(held):
            try:
                sock.send(HEAD[sent:sent + 1] or b"X")
                held[i] = (sock, sent + 1)
            except OSError:
                sock.close()
                closed[0] += 1
                held[i] = connect()
    for sock, _ in held:
        sock.close()


def phase(url: str, port: int, seconds: float, slow: int) -> dict[str, object]:
    results: dict[str, list[float]] = {"healthz": [], "plan": [], "lost": []}
    stop, closed = threading.Event(), [0]
    attacker = threading.Thread(target=slowloris, args=(port, slow, stop, closed), daemon=True) if slow else None
    if attacker:
        attacker.start()
        time.sleep(1.0)
    clients = [threading.Thread(target=honest, args=(url, seconds, seed, results)) for seed in range(4)]
    for c in clients:
        c.start()
    for c in clients:
        c.join()
    stop.set()
    if attacker:
        attacker.join()
    return {"requests": sum(len(v) for v in results.values()), "lost": len(results["lost"]),
            "plan_p50_ms": 1e3 * float(np.median(results["plan"])),
            "health_p50_ms": 1e3 * float(np.median(results["healthz"])),
            "health_max_ms": 1e3 * max(results["healthz"]), "slow_closed": closed[0]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=40.0, help="honest load per phase (default 40: past the 30 s request deadline)")
    parser.add_argument("--slow", type=int, default=200, help="slowloris connections (default 200)")
    args = parser.parse_args()
    policies = {name: SHIPPED_CHECKPOINTS / f"{name}.pt" for name in ("bc", "ours")}
    with PlanningService(default_terrain(), policies=policies, options=four_hosts()) as service:
        service.warm_up()
        http = HttpServer(service, "127.0.0.1", 0)
        try:
            rows = {"alone": phase(http.url, http.port, args.seconds, 0),
                    f"beside {args.slow} slowloris": phase(http.url, http.port, args.seconds, args.slow)}
        finally:
            http.close()
    print("| honest clients | requests | lost | plan p50 ms | health p50 ms | health max ms | slow conns closed |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for name, r in rows.items():
        print(f"| {name} | {r['requests']} | {r['lost']} | {r['plan_p50_ms']:.1f} | {r['health_p50_ms']:.1f} "
              f"| {r['health_max_ms']:.1f} | {r['slow_closed']} |")
    alone, beside = rows.values()
    print(f"\nplan p50 ratio: {beside['plan_p50_ms'] / alone['plan_p50_ms']:.2f}x; "
          f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
