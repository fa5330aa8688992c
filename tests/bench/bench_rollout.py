"""Benchmark: how long a guarded 300 m rollout takes through the server, one client.

    .venv/bin/python tests/bench/bench_rollout.py                 # 20 requests, shipped ours, default terrain
    .venv/bin/python tests/bench/bench_rollout.py --requests 8 --guard onboard

A real server (``PlanningService`` + the zenoh adapter, in this process, the policy pool at its
default 2 threads) on the embedded default terrain with the shipped ``ours``; one zenoh client
asks, one request at a time, for rollouts between random pairs exactly 300 m apart in the
unseen part of the map (``mode: rollout``, the map guard by default). The baseline of the same
run is the single unguarded plan from each start (``mode: single, guard: none``), what one plan
costs end to end. Prints latency p50 / p90, plans per rollout, the server's render and inference
time per plan, and the load average. Target: p50 under 1.5 s.
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

import models.policy.network  # noqa: E402, F401  (torch before any GL context)
from models.flight import GUARDS  # noqa: E402
from server.client import NoeClient  # noqa: E402
from server.messages import GoalPoint, PlanRequest, StartPose  # noqa: E402
from server.service import SHIPPED_CHECKPOINTS, PlanningService  # noqa: E402
from server.session import ZenohSettings  # noqa: E402
from server.zenoh_transport import ZenohServer  # noqa: E402
from terrains import TerrainSplit, default_terrain  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def pairs_300m(emap, n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    unseen = TerrainSplit.of(emap, margin_m=10.0).unseen
    out = []
    while len(out) < n:
        start = unseen.sample(rng, 1)[0]
        angle = rng.uniform(-np.pi, np.pi)
        goal = start + 300.0 * np.array([np.cos(angle), np.sin(angle)])
        if unseen.contains(*goal):
            out.append((start, goal))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--requests", type=int, default=20)
    parser.add_argument("--guard", default="map", choices=GUARDS)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    load_start = os.getloadavg()
    emap = default_terrain()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with PlanningService(emap, policies={"ours": SHIPPED_CHECKPOINTS / "ours.pt"}) as service:
        service.warm_up()
        server = ZenohServer(service, ZenohSettings(listen=(endpoint,), prefix="noebench"))
        try:
            with NoeClient(endpoint, prefix="noebench") as client:
                rows = measure(client, pairs_300m(emap, args.requests, args.seed), args.guard)
        finally:
            server.close()
    report(rows, args.guard, load_start, os.getloadavg())


def measure(client: NoeClient, pairs: list, guard: str) -> dict[str, list]:
    rows: dict[str, list] = {"single": [], "rollout": []}
    for i, (start, goal) in enumerate(pairs):
        for mode in ("single", "rollout"):
            request = PlanRequest("ours", StartPose(*map(float, start)), GoalPoint(*map(float, goal)), mode=mode,
                                  guard="none" if mode == "single" else guard, timeout_s=30.0)
            t0 = time.perf_counter()
            reply = client.plan(request)
            rows[mode].append((time.perf_counter() - t0, reply))
        print(f"request {i + 1}/{len(pairs)}", file=sys.stderr, end="\r")
    return rows


def report(rows: dict[str, list], guard: str, load_start, load_end) -> None:
    print(f"\nours on the default terrain, {len(rows['rollout'])} pairs 300 m apart, one zenoh client; "
          f"load average {load_start[0]:.1f} at start, {load_end[0]:.1f} at end (2 cores).\n")
    print("| request | p50 (s) | p90 (s) | vs single plan (p50) | plans | render ms / plan | inference ms / plan "
          "| reached goal | feasible |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    base = float(np.median([t for t, _ in rows["single"]]))
    for mode, label in (("single", "single plan, guard none (baseline)"), ("rollout", f"rollout 300 m, guard {guard}")):
        times = np.array([t for t, _ in rows[mode]])
        replies = [r for _, r in rows[mode]]
        plans = np.array([r.plans for r in replies], dtype=float)
        render = np.sum([r.render_ms for r in replies]) / plans.sum()
        infer = np.sum([r.inference_ms for r in replies]) / plans.sum()
        print(f"| {label} | {np.median(times):.3f} | {np.percentile(times, 90):.3f} | {np.median(times) / base:.1f} "
              f"| {plans.mean():.1f} | {render:.1f} | {infer:.1f} | {sum(r.reached_goal for r in replies)} / "
              f"{len(replies)} | {sum(r.feasible for r in replies)} / {len(replies)} |")
    p50 = float(np.median([t for t, _ in rows["rollout"]]))
    print(f"\nTarget: a guarded 300 m rollout in under 1.5 s p50 with one client: {p50:.2f} s.")


if __name__ == "__main__":
    main()
