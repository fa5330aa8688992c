"""Benchmark: is every reply called feasible really feasible? (issue 12's honest ``feasible``)

    .venv/bin/python tests/bench/bench_feasible.py                    # 200 pairs, default terrain, shipped checkpoints
    .venv/bin/python tests/bench/bench_feasible.py --pairs 40 --out runs/feasible.json

A real server (``PlanningService`` with the zenoh and HTTP adapters, in this process) on the
embedded default terrain with the shipped ``bc`` and ``ours``; random start/goal pairs 50-400 m
apart anywhere on the map (10 m from its edge). Each pair asks both policies, each request with a
mode (``rollout`` or ``single``) and a guard (``none``, ``onboard``, ``map``) drawn in turn, over
zenoh (three in four) or HTTP; every tenth pair asks the expert too (1 s budget). Each reply is
then checked here, apart from the server, on its JSON waypoints: ``models.expert.verification``'s
dense check (inside the map, above the terrain, turn radius and climb limit) and, for a rollout,
that it ends at the goal. The target: 0 replies called feasible that fail it.

Prints a markdown table per planner, mode and guard (replies, feasible, failing the check,
*called feasible but failing*), the reasons of the infeasible replies by kind, and the load average.
"""

from __future__ import annotations

import argparse
import collections
import itertools
import json
import os
import socket
import sys
import time
import urllib.request
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

import models.policy.network  # noqa: E402, F401  (torch before any GL context)
from models.expert.verification import verify_path  # noqa: E402
from server.client import NoeClient  # noqa: E402
from server.http_transport import HttpServer  # noqa: E402
from server.messages import GoalPoint, PlanReply, PlanRequest, StartPose  # noqa: E402
from server.service import SHIPPED_CHECKPOINTS, PlanningService  # noqa: E402
from server.session import ServiceOptions, ZenohSettings  # noqa: E402
from server.zenoh_transport import ZenohServer  # noqa: E402
from terrains import default_terrain  # noqa: E402

COMBOS = list(itertools.product(("rollout", "single"), ("map", "onboard", "none")))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def random_pairs(emap, n: int, seed: int, margin_m: float = 10.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` pairs 50-400 m apart, uniform over the map shrunk by ``margin_m``."""
    rng = np.random.default_rng(seed)
    sx, sy = emap.size_m
    out = []
    while len(out) < n:
        start = rng.uniform([margin_m, margin_m], [sx - margin_m, sy - margin_m])
        angle, dist = rng.uniform(-np.pi, np.pi), rng.uniform(50.0, 400.0)
        goal = start + dist * np.array([np.cos(angle), np.sin(angle)])
        if margin_m <= goal[0] <= sx - margin_m and margin_m <= goal[1] <= sy - margin_m:
            out.append((start, goal))
    return out


def independent_check(reply: PlanReply, emap, expert, goal: np.ndarray) -> tuple[bool, str]:
    """(passes, why not) from the reply's own JSON waypoints; a rollout must also end at the goal."""
    p = np.asarray(reply.waypoints, dtype=np.float64).reshape(-1, 3)
    if len(p) < 2:
        return False, "no path"
    check = verify_path(p, emap, expert)
    if not check.safe:
        return False, check.unsafe_reason()
    if reply.mode == "rollout" and np.hypot(*(p[-1, :2] - goal[:2])) > expert.goal_tolerance_m:
        return False, "does not end at the goal"
    return True, ""


def ask_http(url: str, request: PlanRequest) -> PlanReply:
    call = urllib.request.Request(f"{url}/plan", data=request.to_json(), method="POST")
    with urllib.request.urlopen(call, timeout=120) as response:
        return PlanReply.from_json(response.read())


def reason_kind(reason: str) -> str:
    for kind in ("under the terrain", "outside the map", "turn too tight", "climb too steep", "gave up",
                 "ran out of its time budget", "does not move", "outside the elevation layers", "no path"):
        if kind in reason:
            return kind
    return reason[:40]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--pairs", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="also write the per-request rows as JSON")
    args = parser.parse_args()
    load_start = os.getloadavg()
    emap = default_terrain()
    policies = {m: SHIPPED_CHECKPOINTS / f"{m}.pt" for m in ("bc", "ours")}
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    rows: list[dict] = []
    t0 = time.perf_counter()
    with PlanningService(emap, policies=policies, options=ServiceOptions(policy_workers=1)) as service:
        service.warm_up()
        zenoh_server = ZenohServer(service, ZenohSettings(listen=(endpoint,), prefix="noebench"))
        http = HttpServer(service, "127.0.0.1", 0)
        try:
            with NoeClient(endpoint, prefix="noebench") as client:
                rows = run(client, http.url, service, random_pairs(emap, args.pairs, args.seed))
        finally:
            http.close()
            zenoh_server.close()
    report(rows, args.pairs, time.perf_counter() - t0, load_start, os.getloadavg())
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(rows, indent=1) + "\n")


def run(client: NoeClient, url: str, service: PlanningService, pairs: list) -> list[dict]:
    rows, combos = [], {name: itertools.cycle(COMBOS) for name in ("bc", "ours")}
    for index, (start, goal) in enumerate(pairs):
        planners = ["bc", "ours"] + (["expert"] if index % 10 == 0 else [])
        for planner in planners:
            mode, guard = next(combos[planner]) if planner != "expert" else (None, "map")
            request = PlanRequest(planner, StartPose(*map(float, start)), GoalPoint(*map(float, goal)),
                                  timeout_s=1.0 if planner == "expert" else 20.0, mode=mode, guard=guard)
            transport = "http" if len(rows) % 4 == 3 else "zenoh"
            reply = ask_http(url, request) if transport == "http" else client.plan(request)
            goal3 = np.append(goal, reply.waypoints[-1][2] if reply.waypoints else 0.0)
            passes, why = independent_check(reply, service.emap, service.expert_config, goal3)
            rows.append({"pair": index, "planner": planner, "mode": reply.mode or "-", "guard": reply.guard or "-",
                         "transport": transport, "feasible": reply.feasible, "passes": passes, "why": why,
                         "reason": reply.reason, "length_m": reply.length_m})
        print(f"pair {index + 1}/{len(pairs)}", file=sys.stderr, end="\r")
    return rows


def report(rows: list[dict], pairs: int, wall_s: float, load_start, load_end) -> None:
    groups = collections.defaultdict(list)
    for r in rows:
        groups[(r["planner"], r["mode"], r["guard"])].append(r)
    print(f"\n{pairs} pairs 50-400 m apart on the default terrain, {len(rows)} replies in {wall_s:.0f} s; "
          f"load average {load_start[0]:.1f} at start, {load_end[0]:.1f} at end (2 cores).\n")
    print("| planner | mode | guard | replies | feasible | fail the independent check | called feasible but failing |")
    print("| --- | --- | --- | ---: | ---: | ---: | ---: |")
    for key in sorted(groups):
        g = groups[key]
        lying = sum(r["feasible"] and not r["passes"] for r in g)
        print(f"| {' | '.join(key)} | {len(g)} | {sum(r['feasible'] for r in g)} | {sum(not r['passes'] for r in g)} "
              f"| {lying} |")
    total_lying = sum(r["feasible"] and not r["passes"] for r in rows)
    honest_no = sum(not r["feasible"] and not r["passes"] for r in rows)
    print(f"| **all** | | | {len(rows)} | {sum(r['feasible'] for r in rows)} "
          f"| {sum(not r['passes'] for r in rows)} | **{total_lying}** |")
    kinds = collections.Counter(reason_kind(r["reason"]) for r in rows if not r["feasible"])
    print(f"\nTarget: 0 replies called feasible that fail the check: **{total_lying}**. Infeasible replies "
          f"that the check also fails: {honest_no}. Reasons of the infeasible replies: "
          + ", ".join(f"{k} {n}" for k, n in kinds.most_common()) + ".")


if __name__ == "__main__":
    main()
