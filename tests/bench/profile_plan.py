"""Where a guarded plan's time goes in the server process: cProfile over whole requests.

    PYTHONPATH=$PWD .venv/bin/python tests/bench/profile_plan.py                   # single+map and rollout+map
    PYTHONPATH=$PWD .venv/bin/python tests/bench/profile_plan.py --requests 100 --top 25

A real ``PlanningService`` on the embedded default terrain with the shipped ``ours`` (onnxruntime,
the render pool: the renders run in their own processes, so here they show as waiting) answers
requests between the seeded 50-100 m pairs of ``bench_server.py`` one at a time, each on this
thread, from the request to its encoded reply (``PlanReply.to_json``). Prints, per request kind, the
functions with the largest cumulative time: ms per plan (a rollout request makes several plans)
and share of the request's time, and the machine's load average.
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
os.environ.setdefault("MUJOCO_GL", "egl")

from bench_server import pairs  # noqa: E402


def profile(service, requests: list, mode: str) -> tuple[pstats.Stats, float, int]:
    """Profile of answering ``requests`` in ``mode``; wall seconds and plans made."""
    from msgspec import structs

    jobs = [structs.replace(r, mode=mode, guard="map") for r in requests]
    for job in jobs[:3]:  # warm
        service.plan(job)
    plans = 0
    profiler = cProfile.Profile()
    t0 = time.perf_counter()
    profiler.enable()
    for job in jobs:
        resolved = service.resolve(job)
        reply = service._policy_reply(resolved, "profile", None)
        reply.to_json()
        plans += reply.plans
    profiler.disable()
    return pstats.Stats(profiler), time.perf_counter() - t0, plans


def table(stats: pstats.Stats, wall_s: float, plans: int, top: int) -> list[str]:
    rows = []
    for (path, line, name), (_cc, _nc, _tt, ct, _callers) in stats.stats.items():  # type: ignore[attr-defined]
        where = path.split("/wt/")[-1].split("site-packages/")[-1]
        rows.append((ct, f"{where}:{line}({name})" if line else name))
    rows.sort(reverse=True)
    out = ["| function | cumulative ms per plan | share |", "| --- | ---: | ---: |"]
    for ct, name in rows[:top]:
        out.append(f"| `{name}` | {1e3 * ct / plans:.2f} | {ct / wall_s:.0%} |")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--requests", type=int, default=60)
    parser.add_argument("--top", type=int, default=30)
    parser.add_argument("--modes", default="single,rollout")
    args = parser.parse_args()
    from server.service import SHIPPED_CHECKPOINTS, PlanningService
    from terrains import default_terrain

    emap = default_terrain()
    requests = pairs(emap, args.requests)
    with PlanningService(emap, policies={"ours": SHIPPED_CHECKPOINTS / "ours.pt"}) as service:
        service.warm_up()
        for mode in args.modes.split(","):
            load = os.getloadavg()[0]
            stats, wall_s, plans = profile(service, requests, mode)
            print(f"\n### `mode {mode}, guard map`: {len(requests)} requests, {plans} plans, "
                  f"{1e3 * wall_s / len(requests):.1f} ms a request under the profiler (load {load:.1f})\n")
            print("\n".join(table(stats, wall_s, plans, args.top)))


if __name__ == "__main__":
    main()
