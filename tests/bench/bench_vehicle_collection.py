"""A vehicle's reproduction against the paper vehicle's, side by side: what its collection costs.

    .venv/bin/python tests/bench/bench_vehicle_collection.py                       # fixed-wing, 10 paths x 2 rounds
    .venv/bin/python tests/bench/bench_vehicle_collection.py --vehicle my-plane.toml --paths 20 --rounds 3

``noe reproduce --preset lite --vehicle V`` collects as many paths as the paper vehicle's and trains the
same networks on their samples, so its time against the paper's is the collection's seconds per path
and the samples a path (the training costs per sample). Both are measured here in one run, in
alternating rounds on one worker each: the ``lite`` preset on the embedded default terrain, and V's
world (``models.vehicle.training_config_for``) on the first true-size training terrain of its
reproduction divided by k (``models.evaluation.reproduce.COUNTRY``, seed ``COUNTRY_SEED``), each round
a fresh directory and pair seed. Run it on an idle machine; the ratio is what to read.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicle", default="fixed-wing", help="a profile name or .toml file")
    parser.add_argument("--paths", type=int, default=10, help="paths per vehicle per round")
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()

    from models.config import preset
    from models.data.collect import collect
    from models.evaluation.reproduce import COUNTRY, COUNTRY_SEED
    from models.vehicle import load_vehicle, scaled_terrain, training_config_for
    from terrains import default_terrain, generate_terrain

    lite = preset("lite")
    world = training_config_for(load_vehicle(args.vehicle), lite)
    k = world.expert.vehicle_scale
    cases = {"paper": (default_terrain(), lite),
             args.vehicle: (scaled_terrain(generate_terrain(COUNTRY_SEED, **COUNTRY), k), world)}
    rows: dict[str, list[tuple[float, int, int]]] = {name: [] for name in cases}
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for name, (emap, config) in cases.items():
                t0 = time.perf_counter()
                summary = collect(emap, config, Path(tmp) / f"{name}-{r}", trajectories=args.paths, workers=1,
                                  seed=7000 + r)
                rows[name].append((time.perf_counter() - t0, summary.feasible, summary.samples_written))
                print(f"round {r + 1} {name}: {summary.feasible} paths, {summary.samples_written} samples, "
                      f"{rows[name][-1][0]:.1f} s", flush=True)
    per_path = {name: sum(w for w, _, _ in v) / sum(p for _, p, _ in v) for name, v in rows.items()}
    samples = {name: sum(s for _, _, s in v) / sum(p for _, p, _ in v) for name, v in rows.items()}
    print(f"\n{'vehicle':<12} {'s a path':>9} {'samples a path':>15} {'s a path, by round':>24}")
    for name, v in rows.items():
        rounds = ", ".join(f"{w / max(p, 1):.2f}" for w, p, _ in v)
        print(f"{name:<12} {per_path[name]:>9.2f} {samples[name]:>15.1f} {rounds:>24}")
    by_round = [(a[0] / a[1]) / (b[0] / b[1]) for a, b in zip(rows[args.vehicle], rows["paper"], strict=True)]
    print(f"{args.vehicle} / paper: {per_path[args.vehicle] / per_path['paper']:.2f}x the collection's time a path "
          f"(median of the rounds {statistics.median(by_round):.2f}x), "
          f"{samples[args.vehicle] / samples['paper']:.2f}x the samples a path")
    print(f"load average {load0[0]:.2f} at the start, {os.getloadavg()[0]:.2f} at the end, {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
