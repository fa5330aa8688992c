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

    .venv/bin/python tests/bench/bench_rollout.py --lengths 300,1000,5000 --baseline /tmp/speed-base

``--lengths``: the cost of a guarded rollout against its length. A large generated terrain (5.4 km
at 2 m, made once and kept in ``--terrain``), the paper vehicle (the ``lite`` preset's expert), the
shipped ``ours`` with a renderer in the process, shown the goal at most 100 m ahead (``AHEAD_M``),
the map guard; ``--pairs`` rollouts of each length (a straight-line distance), each answered as the server does (the rollout, then the reply's
metrics and JSON). Each checkout (this one, and ``--baseline``'s, such as a worktree of ``main``)
flies the same pairs in its own process, in alternating rounds. Prints milliseconds per metre
flown, all of it and without the renders and the network (the guard's share), per length: the
target is a curve flat within 1.5x.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
ROOT = Path(__file__).resolve().parents[2]

import numpy as np  # noqa: E402

import models.policy.network  # noqa: E402, F401  (torch before any GL context)
from models.flight import GUARDS  # noqa: E402
from server.client import NoeClient  # noqa: E402
from server.messages import GoalPoint, PlanRequest, StartPose  # noqa: E402
from server.service import SHIPPED_CHECKPOINTS, PlanningService  # noqa: E402
from server.session import ZenohSettings  # noqa: E402
from server.zenoh_transport import ZenohServer  # noqa: E402
from terrains import TerrainSplit, default_terrain  # noqa: E402

LARGE = {"seed": 38, "size_m": 5400.0, "relief_m": 60.0, "resolution_m": 2.0}
"""The generated terrain of ``--lengths``."""
AHEAD_M = 100.0
"""The policy is shown the goal at most this far ahead, along the line to it: its training headings
point about 112 m ahead, and a goal kilometres away makes it circle (5 plans without getting closer)."""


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
    parser.add_argument("--lengths", help="comma-separated rollout lengths in metres: the cost against length")
    parser.add_argument("--pairs", type=int, default=2, help="with --lengths: rollouts of each length per round")
    parser.add_argument("--rounds", type=int, default=2, help="with --lengths: alternating rounds per checkout")
    parser.add_argument("--baseline", type=Path, help="with --lengths: a checkout of main to measure beside this one")
    parser.add_argument("--terrain", type=Path, default=Path("/tmp/noe-bench-large.npz"),
                        help="with --lengths: where the generated terrain is kept")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.lengths:
        (lengths_worker if args.worker else lengths_main)(args)
        return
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


# -- cost against length --------------------------------------------------------------------------


def lengths_main(args: argparse.Namespace) -> None:
    """Run a worker per checkout and round, alternating; print the curve."""
    from terrains import save_terrain
    from terrains.generation import generate_terrain

    if not args.terrain.exists():
        save_terrain(generate_terrain(**LARGE), args.terrain)
    roots = ([("main", args.baseline.resolve())] if args.baseline else []) + [("this", ROOT)]
    rows: list[dict] = []
    load_start = os.getloadavg()
    for round_ in range(args.rounds):
        for name, root in roots:
            command = [sys.executable, __file__, "--worker", "--lengths", args.lengths, "--pairs", str(args.pairs),
                       "--terrain", str(args.terrain), "--seed", str(args.seed)]
            done = subprocess.run(command, env={**os.environ, "PYTHONPATH": str(root)}, capture_output=True,
                                  text=True, check=True)
            got = json.loads(done.stdout.strip().splitlines()[-1])
            rows += [{**r, "config": name, "round": round_} for r in got]
            print(f"  round {round_ + 1}, {name}: {len(got)} rollouts", file=sys.stderr)
    lengths_report(rows, args, load_start, os.getloadavg())


def lengths_worker(args: argparse.Namespace) -> None:
    """Fly ``--pairs`` rollouts of each length on the large terrain; one JSON line of rows."""
    from models.config import PRESETS
    from models.flight import Rollout, RolloutConfig
    from models.path import PlannedPath
    from models.policy.inference import PolicyPlanner
    from terrains import ElevationLayers, load_terrain
    from terrains.rendering import TerrainRenderer

    emap = load_terrain(args.terrain, LARGE["resolution_m"])
    expert = PRESETS["lite"].expert
    layers = ElevationLayers.build(emap, expert.min_clearance_m, expert.max_clearance_m, expert.clearance_mode)
    policy = PolicyPlanner.load(SHIPPED_CHECKPOINTS / "ours.pt")
    lengths = [float(v) for v in args.lengths.split(",")]
    rng = np.random.default_rng(args.seed)
    rows = []
    with TerrainRenderer(emap, policy.config.camera) as renderer:
        planning = [0.0]

        def plan_at(position: np.ndarray, goal: np.ndarray) -> tuple[PlannedPath, object, object, float]:
            t0 = time.perf_counter()
            away = float(np.hypot(*(goal[:2] - position[:2])))
            ahead = position + min(1.0, AHEAD_M / max(away, 1e-9)) * (goal - position)  # as in training
            path, plan, images = policy.plan_to_goal(renderer, position, ahead)
            planning[0] += time.perf_counter() - t0
            return path, plan, images, 0.0

        plan_at(*far_pair(emap, layers, rng, 100.0))  # warm: GL and the network's first call
        for length in lengths:
            config = RolloutConfig(max_plans=int(3 * length / RolloutConfig().execute_m) + 20)
            rollout = Rollout(plan_at, emap, expert, guard="map", config=config, layers=layers, name="ours")
            for _ in range(args.pairs):
                start, goal = far_pair(emap, layers, rng, length)
                planning[0] = 0.0
                t0 = time.perf_counter()
                result = rollout.run(start, goal)
                result.path.to_json(emap, (), result.path.metrics(emap))  # the reply's share
                wall = time.perf_counter() - t0
                rows.append({"length_m": length, "flown_m": float(result.repairs.flown_m), "wall_s": wall,
                             "planning_s": planning[0], "plans": result.plans, "reached": result.reached_goal,
                             "reason": result.path.reason[:80]})
    print(json.dumps(rows))


def far_pair(emap, layers, rng: np.random.Generator, length: float) -> tuple[np.ndarray, np.ndarray]:
    """A start and goal ``length`` apart, 100 m inside the map, halfway between the layers."""
    lo, hi = 100.0, emap.size_m[0] - 100.0
    while True:
        start = rng.uniform(lo, hi, 2)
        angle = rng.uniform(-np.pi, np.pi)
        goal = start + length * np.array([np.cos(angle), np.sin(angle)])
        if lo <= goal.min() and goal.max() <= hi:
            return (np.append(start, layers.middle(*start)), np.append(goal, layers.middle(*goal)))


def lengths_report(rows: list[dict], args: argparse.Namespace, load_start, load_end) -> None:
    print(f"\nGuarded rollouts (map guard) on a generated {LARGE['size_m'] / 1e3:g} km map at "
          f"{LARGE['resolution_m']:g} m, shipped ours, paper vehicle; {args.pairs} per length and round, "
          f"{args.rounds} rounds; load average {load_start[0]:.1f} at start, {load_end[0]:.1f} at end (2 cores).\n")
    print("| checkout | length | rollouts | flown m (mean) | reached | ms per metre | guard + reply ms per metre "
          "| plans per 100 m |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    curves: dict[str, list[float]] = {}
    for config in dict.fromkeys(r["config"] for r in rows):
        for length in dict.fromkeys(r["length_m"] for r in rows):
            mine = [r for r in rows if r["config"] == config and r["length_m"] == length]
            flown = sum(r["flown_m"] for r in mine)
            per_m = 1e3 * sum(r["wall_s"] for r in mine) / flown
            guard = 1e3 * sum(r["wall_s"] - r["planning_s"] for r in mine) / flown
            curves.setdefault(config, []).append(per_m)
            print(f"| {config} | {length:g} m | {len(mine)} | {flown / len(mine):.0f} | "
                  f"{sum(r['reached'] for r in mine)} | {per_m:.2f} | {guard:.2f} | "
                  f"{100 * sum(r['plans'] for r in mine) / flown:.2f} |")
    for config, curve in curves.items():
        print(f"\n{config}: ms per metre, largest over smallest across the lengths {max(curve) / min(curve):.2f}x "
              "(target <= 1.5)")
    for r in rows:
        if not r["reached"]:
            print(f"- {r['config']} {r['length_m']:g} m: stopped after {r['flown_m']:.0f} m: {r['reason']}")


if __name__ == "__main__":
    main()
