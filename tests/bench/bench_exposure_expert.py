"""Does the exposure-aware expert hide? Plain NOE expert against the exposure term, same seed and iterations.

    .venv/bin/python tests/bench/bench_exposure_expert.py [--pairs 20] [--iterations 1500] [--gammas 10,15,20]

On the default terrain: seeded 50-100 m pairs (``models.evaluation.runs.sample_pairs``, seed 0), each
watched by 3 observers on the ground (eye 2 m up) within 400 m of its midpoint that leave the terrain
something to hide behind: an observer is kept only if it sees neither the start nor the goal (at
their mid-band altitude: the vehicle leaves from cover and arrives in cover) and sees at least 20 %
of the straight line between them at mid-band (it watches the way across). A pair is used when the
plain NOE expert's path is 20-90 % exposed to its three observers; the first ``--pairs`` such pairs
make the table. Both experts stop after ``--iterations`` RRT* iterations with the same seed, so the
comparison does not depend on the machine's load; exposure is measured on the flown samples with the
exact sight lines (``terrains.path_exposure.path_exposure``). Prints markdown tables: per pair, and the
summary per gamma (exposure cut = 1 - mean aware exposure / mean plain exposure; longer = mean aware
length / mean plain length - 1).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

CANDIDATE_PAIRS = 400
"""Pairs drawn to find ``--pairs`` that qualify."""
MIN_WATCHED = 0.2
"""An observer must see at least this share of the straight line between start and goal."""


def watchers(emap, pair, middle, rng):
    """Three observers within 400 m that see the way across but neither end (see the docstring)."""
    from models.evaluation.exposure_study import seed_observers
    from terrains import line_of_sight

    t = np.linspace(0.0, 1.0, 52)[1:-1, None]
    line = pair.start + t * (pair.goal - pair.start)
    line[:, 2] = middle(line[:, 0], line[:, 1])
    ends = np.stack([pair.start, pair.goal])

    def covered_ends_watched_way(observer) -> bool:
        eye = observer.eye(emap)
        if line_of_sight(emap, np.repeat(eye[None], 2, axis=0), ends).any():
            return False
        return line_of_sight(emap, np.repeat(eye[None], len(line), axis=0), line).mean() >= MIN_WATCHED

    return seed_observers(emap, ends[:, :2].mean(axis=0), rng, accept=covered_ends_watched_way, tries=400)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=20)
    parser.add_argument("--iterations", type=int, default=1500)
    parser.add_argument("--gammas", default="15", help="exposure weights to compare, comma-separated")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    gammas = [float(g) for g in args.gammas.split(",")]

    from models.config import ExpertConfig
    from models.evaluation.runs import sample_pairs
    from models.expert.planner import ExpertPlanner
    from models.path import Waypoint
    from terrains import default_terrain, path_exposure

    emap = default_terrain()
    plain = ExpertPlanner(emap, ExpertConfig())
    aware = {g: ExpertPlanner(emap, ExpertConfig(gamma=g)) for g in gammas}
    rows = []
    print(f"load average at start: {', '.join(f'{v:.2f}' for v in os.getloadavg())}; {args.iterations} RRT* "
          f"iterations, seed {args.seed}\n", file=sys.stderr)
    for pair in sample_pairs(emap, CANDIDATE_PAIRS, args.seed):
        observers = watchers(emap, pair, plain.layers.middle, np.random.default_rng([args.seed, pair.index]))
        if len(observers) < 3:
            continue
        start, goal = Waypoint(*pair.start), Waypoint(*pair.goal)
        base = plain.plan(start, goal, time_s=600, seed=args.seed, iterations=args.iterations)
        seen = path_exposure(base.positions, emap, observers).share if base.feasible else float("nan")
        if not 0.2 <= seen <= 0.9:
            continue
        row = {"pair": pair.index, "plain": (seen, base.metrics(emap).length_m, base.planning_time_s)}
        for g, planner in aware.items():
            t0 = time.perf_counter()
            path = planner.plan(start, goal, time_s=600, seed=args.seed, iterations=args.iterations,
                                observers=observers)
            row[g] = (path_exposure(path.positions, emap, observers).share, path.metrics(emap).length_m,
                      time.perf_counter() - t0)
        rows.append(row)
        print(f"pair {pair.index}: " + ", ".join(f"{k}: {v[0]:.2f} seen, {v[1]:.0f} m" for k, v in row.items()
                                                  if k != "pair"), file=sys.stderr, flush=True)
        if len(rows) == args.pairs:
            break
    print_tables(rows, gammas)
    print(f"\nload average at end: {', '.join(f'{v:.2f}' for v in os.getloadavg())}")


def print_tables(rows: list[dict], gammas: list[float]) -> None:
    head = "| pair | plain: seen | plain: length (m) | " + " | ".join(
        f"gamma {g:g}: seen | gamma {g:g}: length (m)" for g in gammas) + " |"
    print(head)
    print("|" + " ---: |" * (3 + 2 * len(gammas)))
    for row in rows:
        cells = [f"{row['plain'][0]:.2f}", f"{row['plain'][1]:.1f}"]
        for g in gammas:
            cells += [f"{row[g][0]:.2f}", f"{row[g][1]:.1f}"]
        print(f"| {row['pair']} | " + " | ".join(cells) + " |")
    plain = np.array([row["plain"] for row in rows])
    print(f"\n{len(rows)} pairs; plain NOE expert: mean exposure {plain[:, 0].mean():.3f}, mean length "
          f"{plain[:, 1].mean():.1f} m, mean planning time {plain[:, 2].mean():.1f} s\n")
    print("| expert | mean exposure | exposure cut | mean length (m) | longer | pairs less exposed | "
          "mean planning time (s) |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    print(f"| plain NOE | {plain[:, 0].mean():.3f} | – | {plain[:, 1].mean():.1f} | – | – | {plain[:, 2].mean():.1f} |")
    for g in gammas:
        a = np.array([row[g] for row in rows])
        print(f"| exposure-aware, gamma {g:g} | {a[:, 0].mean():.3f} | {1 - a[:, 0].mean() / plain[:, 0].mean():.1%} "
              f"| {a[:, 1].mean():.1f} | {a[:, 1].mean() / plain[:, 1].mean() - 1:+.1%} | "
              f"{int((a[:, 0] < plain[:, 0] - 1e-9).sum())} / {len(rows)} | {a[:, 2].mean():.1f} |")


if __name__ == "__main__":
    main()
