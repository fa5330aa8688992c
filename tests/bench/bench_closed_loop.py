"""Benchmark: the policies flown closed loop with each guard (issue 12's targets).

    .venv/bin/python tests/bench/bench_closed_loop.py                 # shipped checkpoints, default terrain
    .venv/bin/python tests/bench/bench_closed_loop.py --bc B.pt --ours O.pt --out runs/closed_loop.json

Two pair sets on the embedded default terrain, both in its unseen part: the Table-1 pairs
(``noe evaluate``'s: 20 pairs 50-100 m apart, seed 0) and 20 pairs 100-400 m apart (seed 0). On
each, ``bc`` and ``ours`` fly the receding-horizon rollout of ``models.flight`` — the server's own
routine, through ``models.evaluation.runs.run_closed_loop`` — once per guard: ``none`` (raw, the
baseline of the same run), ``onboard`` (no map), ``map``. Prints one markdown table per pair set:
collision-free, reached goal, mean z, mean height above the terrain, dynamically infeasible share,
plans per pair, how often and by how much the guard changed a plan, the wall time per rollout;
then the comparisons the targets name (ours against BC above the terrain with the map guard; what
the guard costs in height). Rerun it with retrained checkpoints with ``--bc`` / ``--ours``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

import models.policy.network  # noqa: E402, F401  (torch before any GL context)
from models.evaluation.results import summarise_closed_loop  # noqa: E402
from models.evaluation.runs import run_closed_loop, sample_pairs  # noqa: E402
from models.flight import GUARDS  # noqa: E402
from models.path import json_safe  # noqa: E402
from models.policy.inference import PolicyPlanner  # noqa: E402
from server.service import SHIPPED_CHECKPOINTS  # noqa: E402
from terrains import default_terrain  # noqa: E402
from terrains.rendering import TerrainRenderer  # noqa: E402

PAIR_SETS = {"Table-1 pairs (50-100 m)": (50.0, 100.0), "pairs 100-400 m": (100.0, 400.0)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--bc", type=Path, default=SHIPPED_CHECKPOINTS / "bc.pt")
    parser.add_argument("--ours", type=Path, default=SHIPPED_CHECKPOINTS / "ours.pt")
    parser.add_argument("--pairs", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--guards", default=",".join(GUARDS))
    parser.add_argument("--out", type=Path, default=None, help="also write the summaries as JSON")
    args = parser.parse_args()
    guards = [g for g in args.guards.split(",") if g]
    load_start = os.getloadavg()
    emap = default_terrain()
    policies = {"bc": PolicyPlanner.load(args.bc), "ours": PolicyPlanner.load(args.ours)}
    expert = policies["ours"].config.expert
    doc: dict = {"checkpoints": {"bc": str(args.bc), "ours": str(args.ours)}, "sets": {}}
    for title, (lo, hi) in PAIR_SETS.items():
        pairs = sample_pairs(emap, args.pairs, args.seed, min_distance_m=lo, max_distance_m=hi, expert=expert)
        rows = {}
        for name, policy in policies.items():
            with TerrainRenderer(emap, policy.config.camera) as renderer:
                policy.plan_to_goal(renderer, pairs[0].start, pairs[0].goal)  # warm-up
                for guard in guards:
                    t0 = time.perf_counter()
                    results = run_closed_loop(name, policy, renderer, emap, pairs, expert, guard)  # type: ignore[arg-type]
                    row = summarise_closed_loop(results)
                    row["wall_s_per_rollout"] = (time.perf_counter() - t0) / len(pairs)
                    rows[(name, guard)] = row
                    print(f"{title}: {name} {guard}: collision-free {row['collision_free']}, reached "
                          f"{row['reached_goal']}", file=sys.stderr)
        doc["sets"][title] = {f"{n}/{g}": r for (n, g), r in rows.items()}
        print(table(title, rows, args.pairs))
    print(f"Load average {load_start[0]:.1f} at start, {os.getloadavg()[0]:.1f} at end (2 cores); "
          f"checkpoints {args.bc}, {args.ours}.")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(json_safe(doc), indent=1) + "\n")


def table(title: str, rows: dict, pairs: int) -> str:
    lines = [f"\n### {title}\n",
             "| planner | guard | collision-free | reached goal | mean z (m) | mean AGL (m) | dyn. infeasible "
             "| plans / pair | plans changed | height added (m, mean / max) | s / rollout |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for (name, guard), r in rows.items():
        lines.append(f"| {name} | {guard} | {r['collision_free']} / {pairs} | {r['reached_goal']} / {pairs} "
                     f"| {r['avg_path_elevation_m']:.2f} | {r['avg_height_above_terrain_m']:.2f} "
                     f"| {r['dynamic_infeasible_share']:.3f} | {r['plans_per_pair']:.1f} "
                     f"| {100 * r['guard_changed_share']:.0f} % | {r['mean_height_added_m']:.2f} / "
                     f"{r['max_height_added_m']:.2f} | {r['wall_s_per_rollout']:.2f} |")
    notes = []
    for guard in ("map", "onboard"):
        if ("ours", guard) in rows and ("bc", guard) in rows:
            ours, bc = rows[("ours", guard)], rows[("bc", guard)]
            lower = 100 * (bc["avg_height_above_terrain_m"] - ours["avg_height_above_terrain_m"]) / \
                bc["avg_height_above_terrain_m"]
            notes.append(f"guard {guard}: ours {ours['avg_height_above_terrain_m']:.2f} m above the terrain vs "
                         f"BC {bc['avg_height_above_terrain_m']:.2f} m ({lower:.1f} % lower)")
    for name in ("ours", "bc"):
        if (name, "none") in rows and (name, "map") in rows:
            raw, guarded = rows[(name, "none")], rows[(name, "map")]
            notes.append(f"{name}: raw {raw['avg_height_above_terrain_m']:.2f} m, map-guarded "
                         f"{guarded['avg_height_above_terrain_m']:.2f} m above the terrain "
                         f"(the raw rollouts stop where they hit the terrain: {raw['collision_free']} of {pairs} "
                         "flew the whole way)")
    return "\n".join(lines) + "\n\n" + "; ".join(notes) + ".\n"


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
