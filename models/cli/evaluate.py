"""``noe evaluate`` and ``noe reproduce``: the paper's Table 1, and the whole pipeline that makes it.

    noe evaluate --terrain T.tif --policy bc=models/checkpoints/bc.pt --policy ours=models/checkpoints/ours.pt \\
        --pairs 20 --seed 0 --expert-time-s 45 --out runs/eval
    noe evaluate ... --receding-horizon          # add the closed-loop table: every guard (none, onboard, map)
    noe evaluate ... --guard map,onboard         # the closed-loop table with these guards only
    noe evaluate ... --min-distance-m 100 --max-distance-m 400   # longer pairs than the paper's 50-100 m
    noe evaluate ... --policy-backend torch      # the checkpoints on torch (default: onnxruntime, as served)
    noe evaluate ... --workers 2                 # the expert's pairs on 2 local processes
    noe evaluate ... --cluster tcp://HEAD:8786   # or on a running Dask cluster (docs/scaling.md)
    noe evaluate ... --expert-cache runs/expert.json   # plan the expert once for many evaluations
    noe reproduce --preset lite --out runs/lite  # terrain -> collect -> train bc, ours -> evaluate
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from terrains.errors import NoeError

from ..config import PRECISIONS
from .collect import add_cluster_argument, add_image_size_argument


def register(subparsers: argparse._SubParsersAction) -> None:
    ev = subparsers.add_parser("evaluate", help="compare the expert and policies on start/goal pairs (Table 1)",
                               description="Evaluate the expert and policies on the same seeded pairs in the "
                                           "terrain's unseen part; writes results.json, results.md and figures.")
    ev.add_argument("--terrain", required=True, type=Path, help="terrain file (.tif, .npy, .npz)")
    ev.add_argument("--policy", action="append", default=[], metavar="NAME=CKPT",
                    help="a policy checkpoint under a name (repeatable), e.g. ours=models/checkpoints/ours.pt")
    _add_common(ev)
    ev.add_argument("--workers", type=int, default=1,
                    help="local processes planning the expert's pairs (default 1: this process)")
    ev.add_argument("--expert-cache", type=Path, default=None, metavar="FILE",
                    help="reuse the expert's answers from FILE when it holds these pairs, configuration, budget "
                         "and seed, else plan and store them there (for studies of many policies)")
    ev.add_argument("--receding-horizon", action="store_true",
                    help="also fly each policy closed loop to the goal, re-planning (not the paper's protocol), "
                         "once per guard")
    ev.add_argument("--guard", default=None, metavar="G[,G...]",
                    help="guards of the closed-loop table: none, onboard, map (default all; implies "
                         "--receding-horizon)")
    ev.add_argument("--min-distance-m", type=float, default=50.0, help="shortest start-goal distance (paper: 50)")
    ev.add_argument("--max-distance-m", type=float, default=100.0, help="longest start-goal distance (paper: 100)")
    ev.add_argument("--policy-backend", choices=("onnx", "torch"), default="onnx",
                    help="what runs the policies: onnx (default, onnxruntime, as `noe serve`) or torch")
    ev.add_argument("--out", required=True, type=Path, help="output directory")
    ev.set_defaults(func=run_evaluate)

    rp = subparsers.add_parser("reproduce", help="terrain -> collect -> train bc and ours -> evaluate, resumable",
                               description="Run the whole reproduction; each stage is skipped when its output "
                                           "exists, so an interrupted run resumes where it stopped.")
    rp.add_argument("--preset", default="lite", choices=("lite", "paper"))
    rp.add_argument("--out", required=True, type=Path, help="run directory")
    rp.add_argument("--trajectories", type=int, default=None, help="expert trajectories (default: the preset's)")
    rp.add_argument("--steep-trajectories", type=int, default=None,
                    help="expert trajectories on the second, steep generated terrain, 0 for none (default: the "
                         "preset's)")
    rp.add_argument("--epochs", type=int, default=None, help="joint training epochs (default: the preset's)")
    rp.add_argument("--depth-epochs", type=int, default=None,
                    help="epochs of the depth stage before them, 0 for none (default: the preset's)")
    rp.add_argument("--precision", choices=PRECISIONS, default=None,
                    help="arithmetic of the convolutions in training (default: the preset's)")
    rp.add_argument("--depth-widths", type=int, nargs=4, default=None, metavar="W",
                    help="stage widths of the depth branch's encoder (default: the preset's widths)")
    add_image_size_argument(rp)
    rp.add_argument("--depth-view-heights", type=float, nargs=2, default=None, metavar=("LOW", "HIGH"),
                    help="collect each sample's depth view at its height + U(LOW, HIGH) m for the depth stage "
                         "(default: the preset's, none)")
    rp.add_argument("--depth-view-share", type=float, default=None, metavar="P",
                    help="with --depth-view-heights: the share of the joint stage's samples the planner sees from "
                         "their depth view (default: the preset's, 0)")
    rp.add_argument("--workers", type=int, default=2,
                    help="local processes collecting and planning the expert's evaluation pairs (default 2)")
    rp.add_argument("--terrain-seed", type=int, default=None,
                    help="generate a terrain with this seed (default: the embedded default terrain)")
    rp.add_argument("--run-seed", type=int, default=0,
                    help="seed of the collection and the training (default 0): another seed is an "
                         "independent reproduction")
    rp.add_argument("--expert-cache", type=Path, default=None, metavar="FILE",
                    help="reuse the evaluation expert's answers from FILE (see noe evaluate)")
    _add_common(rp)
    rp.set_defaults(func=run_reproduce)


def _add_common(p: argparse.ArgumentParser) -> None:
    add_cluster_argument(p)
    p.add_argument("--pairs", type=int, default=20, help="start/goal pairs (paper: 20)")
    p.add_argument("--seed", type=int, default=0, help="seed of the pairs")
    p.add_argument("--expert-time-s", type=float, default=45.0, help="expert planning budget per pair")


def parse_policies(specs: list[str]) -> dict[str, Path]:
    """``NAME=CKPT`` strings into an ordered {name: path}; names unique and not ``expert``."""
    policies: dict[str, Path] = {}
    for spec in specs:
        name, sep, path = spec.partition("=")
        name = name.strip()
        if not sep or not name or not path:
            raise NoeError(f"--policy wants NAME=CKPT, got {spec!r}")
        if name == "expert" or name in policies:
            raise NoeError(f"policy name {name!r} is reserved or given twice")
        if not Path(path).is_file():
            raise NoeError(f"checkpoint {path} for policy {name!r} does not exist")
        policies[name] = Path(path)
    return policies


def parse_guards(spec: str | None, receding: bool) -> tuple[str, ...]:
    """``--guard`` as a tuple of guards (every guard when only ``--receding-horizon`` is given)."""
    from ..flight import GUARDS

    if spec is None:
        return GUARDS if receding else ()
    guards = tuple(g.strip() for g in spec.split(",") if g.strip())
    unknown = [g for g in guards if g not in GUARDS]
    if unknown or not guards or len(set(guards)) != len(guards):
        raise NoeError(f"--guard wants distinct guards among {', '.join(GUARDS)}, got {spec!r}")
    return guards


def check_budget(pairs: int, expert_time_s: float, workers: int) -> None:
    if workers < 1:
        raise NoeError(f"--workers must be at least 1, got {workers}")
    if pairs < 1:
        raise NoeError(f"--pairs must be at least 1, got {pairs}")
    if not expert_time_s > 0:
        raise NoeError(f"--expert-time-s must be positive, got {expert_time_s}")


def run_evaluate(args: argparse.Namespace) -> int:
    from terrains import load_terrain

    from ..evaluation.results import evaluate_to_dir

    check_budget(args.pairs, args.expert_time_s, args.workers)
    guards = parse_guards(args.guard, args.receding_horizon)
    if not 0 < args.min_distance_m <= args.max_distance_m:
        raise NoeError(f"need 0 < --min-distance-m <= --max-distance-m, got {args.min_distance_m:g} "
                       f"and {args.max_distance_m:g}")
    policies = parse_policies(args.policy)
    emap = load_terrain(args.terrain)
    doc = evaluate_to_dir(emap, policies, args.out, pairs=args.pairs, seed=args.seed,
                          expert_time_s=args.expert_time_s, workers=args.workers, cluster=args.cluster,
                          guards=guards, distance_m=(args.min_distance_m, args.max_distance_m),
                          policy_backend=args.policy_backend, expert_cache=args.expert_cache)
    print_summary(doc, args.out)
    return 0


def print_summary(doc: dict, out: Path) -> None:
    """A few lines per planner on stderr."""
    print(f"noe evaluate: {doc['pairs']} pairs -> {out}/results.json, results.md, figures", file=sys.stderr)
    for name, row in doc["planners"].items():
        length, z, agl = (row.get(k) for k in ("avg_path_length_m", "avg_path_elevation_m",
                                                "avg_height_above_terrain_m"))
        print(f"  {name:>8}: length {_m(length)} m, mean z {_m(z)} m, above terrain {_m(agl)} m, "
              f"collision-free {row['collision_free']}/{doc['pairs']}, seen {_share(row.get('avg_exposure_share'))}, "
              f"{row['inference_ms_mean']:.1f} ms", file=sys.stderr)
    for name, by_guard in doc.get("closed_loop", {}).get("planners", {}).items():
        for guard, row in by_guard.items():
            print(f"  {name:>8} closed loop, guard {guard}: collision-free {row['collision_free']}/{doc['pairs']}, "
                  f"reached goal {row['reached_goal']}/{doc['pairs']}, above terrain "
                  f"{_m(row['avg_height_above_terrain_m'])} m", file=sys.stderr)


def _m(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def _share(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.0f} %"


def run_reproduce(args: argparse.Namespace) -> int:
    from ..evaluation.reproduce import ReproduceSettings, reproduce

    check_budget(args.pairs, args.expert_time_s, args.workers)
    settings = ReproduceSettings(preset=args.preset, out=args.out, trajectories=args.trajectories,
                                 steep_trajectories=args.steep_trajectories, epochs=args.epochs,
                                 depth_epochs=args.depth_epochs, precision=args.precision,
                                 depth_widths=None if args.depth_widths is None else tuple(args.depth_widths),
                                 depth_view_heights_m=None if args.depth_view_heights is None
                                 else tuple(args.depth_view_heights),
                                 depth_view_share=args.depth_view_share, image_size=args.image_size,
                                 workers=args.workers,
                                 cluster=args.cluster, terrain_seed=args.terrain_seed,
                                 pairs=args.pairs, seed=args.seed, expert_time_s=args.expert_time_s,
                                 run_seed=args.run_seed, expert_cache=args.expert_cache)
    doc = reproduce(settings)
    print_summary(doc, args.out / "eval")
    return 0
