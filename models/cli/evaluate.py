"""``noe evaluate`` and ``noe reproduce``: the paper's Table 1, and the whole pipeline that makes it.

    noe evaluate --terrain T.tif --policy bc=models/checkpoints/bc.pt --policy ours=models/checkpoints/ours.pt \\
        --pairs 20 --seed 0 --out runs/eval      # the expert 10 s a pair, on every core
    noe evaluate ... --receding-horizon          # add the closed-loop table: every guard (none, onboard, map)
    noe evaluate ... --guard map,onboard         # the closed-loop table with these guards only
    noe evaluate ... --guard onboard --onboard-calibration cal.json   # the onboard guard's own margin
    noe evaluate ... --fly --wind 1.0,0.5 --gust-mps 0.3 --pose-noise-m 0.2   # add the flown table:
                                                 # the fixed-wing model, gatekeeper commits, in wind
    noe evaluate ... --min-distance-m 100 --max-distance-m 400   # longer pairs than the paper's 50-100 m
    noe evaluate ... --policy-backend torch      # the checkpoints on torch (default: onnxruntime, as served)
    noe evaluate ... --workers 1 --expert-time-s 45   # the expert in this process, 45 s a pair
    noe evaluate ... --set expert.algorithm=rrtconnect  # another expert than the checkpoints' own
    noe evaluate ... --cluster tcp://HEAD:8786   # or on a running Dask cluster (docs/scaling.md)
    noe evaluate ... --expert-cache runs/expert.json   # plan the expert once for many evaluations
    noe evaluate --terrain big.tif --vehicle fixed-wing --min-distance-m 2000 --max-distance-m 6000 --out runs/fw
    noe evaluate --terrain jacksboro.tif --vehicle paper-x22 --policy bc=... --policy ours=... \\
        --min-distance-m 2000 --max-distance-m 6000 --receding-horizon   # the policies in their world x22.22
    noe reproduce --preset lite --out runs/lite  # terrain -> collect -> train bc, ours -> evaluate
    noe reproduce --out runs/small --set data.trajectories=300 --config recipe.toml
    noe reproduce --preset lite --vehicle fixed-wing --out runs/fw   # a real aircraft's own policies

``--set`` and ``--config`` (``models.config_overrides``) change the expert of ``noe evaluate``
(whose policies keep their checkpoints' configuration; its expert is the first checkpoint's) and any
section of ``noe reproduce``'s preset.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from terrains.errors import NoeError

from ..config import PRESET_NAMES, TABLE_1_EXPERT_TIME_S, ExpertConfig
from ..config_overrides import add_config_arguments
from ..policy.inference import BACKENDS
from .collect import add_cluster_argument
from .expert import add_vehicle_argument

if TYPE_CHECKING:
    from ..evaluation.flown import Conditions
    from ..vehicle import VehicleProfile

EVALUATE_SECTIONS = ("expert",)
"""The policies plan with their checkpoints' configuration; the expert's may change."""
REPRODUCE_SECTIONS = ("camera", "expert", "data", "policy", "train")


def register(subparsers: argparse._SubParsersAction) -> None:
    ev = subparsers.add_parser("evaluate", help="compare the expert and policies on start/goal pairs (Table 1)",
                               description="Evaluate the expert and policies on the same seeded pairs in the "
                                           "terrain's unseen part; writes results.json, results.md and figures.")
    ev.add_argument("--terrain", required=True, type=Path, help="terrain file (.tif, .npy, .npz)")
    ev.add_argument("--policy", action="append", default=[], metavar="NAME=CKPT",
                    help="a policy checkpoint under a name (repeatable), e.g. ours=models/checkpoints/ours.pt")
    _add_common(ev)
    add_config_arguments(ev, EVALUATE_SECTIONS)
    ev.add_argument("--expert-cache", type=Path, default=None, metavar="FILE",
                    help="reuse the expert's answers from FILE when it holds these pairs, configuration, budget "
                         "and seed, else plan and store them there (for studies of many policies)")
    ev.add_argument("--receding-horizon", action="store_true",
                    help="also fly each policy closed loop to the goal, re-planning (not the paper's protocol), "
                         "once per guard")
    ev.add_argument("--guard", default=None, metavar="G[,G...]",
                    help="guards of the closed-loop table: none, onboard, map (default all; implies "
                         "--receding-horizon)")
    ev.add_argument("--onboard-calibration", type=Path, default=None, metavar="FILE",
                    help="the onboard guard's error model and margin for every policy, from "
                         "tests/bench/calibrate_onboard.py (default: each checkpoint's pair's own, "
                         "onboard_calibration.json beside it, else the shipped one)")
    ev.add_argument("--fly", action="store_true",
                    help="also fly the expert and each policy (per guard; map and onboard by default) with the "
                         "fixed-wing model and gatekeeper commits: the flown table")
    ev.add_argument("--wind", default="0,0", metavar="EAST,NORTH",
                    help="mean wind of the flown table in m/s towards east and north (default 0,0)")
    ev.add_argument("--gust-mps", type=float, default=0.0,
                    help="gusts of the flown table: standard deviation of each horizontal component, m/s")
    ev.add_argument("--pose-noise-m", type=float, default=0.0,
                    help="noise (standard deviation per axis) on the pose the planners see in the flown table")
    ev.add_argument("--min-distance-m", type=float, default=50.0, help="shortest start-goal distance (paper: 50)")
    ev.add_argument("--max-distance-m", type=float, default=100.0, help="longest start-goal distance (paper: 100)")
    ev.add_argument("--policy-backend", choices=BACKENDS, default="onnx",
                    help="what runs the policies: onnx (default, onnxruntime, as `noe serve`) or torch")
    add_vehicle_argument(ev)
    ev.add_argument("--out", required=True, type=Path, help="output directory")
    ev.set_defaults(func=run_evaluate)

    rp = subparsers.add_parser("reproduce", help="terrain -> collect -> train bc and ours -> evaluate, resumable",
                               description="Run the whole reproduction; each stage is skipped when its output "
                                           "exists, so an interrupted run resumes where it stopped.")
    rp.add_argument("--preset", default="lite", choices=PRESET_NAMES)
    rp.add_argument("--out", required=True, type=Path, help="run directory")
    add_config_arguments(rp, REPRODUCE_SECTIONS)
    rp.add_argument("--terrain-seed", type=int, default=None,
                    help="generate a terrain with this seed (default: the embedded default terrain)")
    rp.add_argument("--run-seed", type=int, default=0,
                    help="seed of the collection and the training (train.seed; default 0): another seed is an "
                         "independent reproduction")
    rp.add_argument("--expert-cache", type=Path, default=None, metavar="FILE",
                    help="reuse the evaluation expert's answers from FILE (see noe evaluate)")
    add_vehicle_argument(rp, "the paper's; a larger vehicle's policies train in its world scaled down to the "
                             "paper's turn radius, on true-size generated country")
    _add_common(rp)
    rp.set_defaults(func=run_reproduce)


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=int, default=None,
                   help="local processes that plan the expert's pairs (and collect, for reproduce; default: "
                        "this machine's cores, 1 plans in this process)")
    add_cluster_argument(p)
    p.add_argument("--pairs", type=int, default=20, help="start/goal pairs (paper: 20)")
    p.add_argument("--seed", type=int, default=0, help="seed of the pairs")
    p.add_argument("--expert-time-s", type=float, default=TABLE_1_EXPERT_TIME_S,
                   help=f"expert planning budget per pair (default {TABLE_1_EXPERT_TIME_S:g}, README's Table 1)")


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


def check_budget(pairs: int, expert_time_s: float, workers: int | None) -> None:
    if workers is not None and workers < 1:
        raise NoeError(f"--workers must be at least 1, got {workers}")
    if pairs < 1:
        raise NoeError(f"--pairs must be at least 1, got {pairs}")
    if not expert_time_s > 0:
        raise NoeError(f"--expert-time-s must be positive, got {expert_time_s}")


def run_evaluate(args: argparse.Namespace) -> int:
    from terrains import load_terrain

    from ..config_overrides import overrides
    from ..evaluation.results import evaluate_to_dir
    from ..evaluation.runs import machine_cores
    from ..flight.calibration import OnboardCalibration
    from ..vehicle import load_vehicle

    check_budget(args.pairs, args.expert_time_s, args.workers)
    guards = parse_guards(args.guard, args.receding_horizon)
    if not 0 < args.min_distance_m <= args.max_distance_m:
        raise NoeError(f"need 0 < --min-distance-m <= --max-distance-m, got {args.min_distance_m:g} "
                       f"and {args.max_distance_m:g}")
    table = overrides(args, EVALUATE_SECTIONS, "evaluate")
    policies = parse_policies(args.policy)
    vehicle = None if args.vehicle is None else load_vehicle(args.vehicle)
    expert = evaluation_expert(policies, table.get("expert"), args.policy_backend, vehicle)
    workers = min(machine_cores(), args.pairs) if args.workers is None else args.workers
    emap = load_terrain(args.terrain)
    fly = flight_conditions(args, expert or ExpertConfig()) if args.fly else None
    calibration = None if args.onboard_calibration is None else OnboardCalibration.load(args.onboard_calibration)
    doc = evaluate_to_dir(emap, policies, args.out, pairs=args.pairs, seed=args.seed,
                          expert_time_s=args.expert_time_s, workers=workers, cluster=args.cluster,
                          guards=guards, distance_m=(args.min_distance_m, args.max_distance_m),
                          policy_backend=args.policy_backend, expert_cache=args.expert_cache, expert_config=expert,
                          fly=fly, vehicle=vehicle, onboard_calibration=calibration)
    print_summary(doc, args.out)
    return 0


def flight_conditions(args: argparse.Namespace, expert: ExpertConfig) -> Conditions:
    """``--wind``, ``--gust-mps`` and ``--pose-noise-m`` as the flown table's conditions, checked before any
    work (negative, not finite, or more wind than the vehicle can fly in: one line)."""
    from ..evaluation.flown import Conditions
    from ..flight.fixed_wing import Wind, WindError

    try:
        east, north = (float(v) for v in args.wind.split(","))
    except ValueError:
        raise NoeError(f"--wind wants EAST,NORTH in m/s, got {args.wind!r}") from None
    if not (math.isfinite(args.pose_noise_m) and args.pose_noise_m >= 0):
        raise WindError(f"--pose-noise-m must be a non-negative number, got {args.pose_noise_m!r}")
    conditions = Conditions(Wind(east, north, args.gust_mps), args.pose_noise_m)
    conditions.check(expert)
    return conditions


def evaluation_expert(policies: dict[str, Path], table: dict | None, backend: str,
                      vehicle: VehicleProfile | None = None) -> ExpertConfig | None:
    """The expert over the first checkpoint's (the defaults without one): for ``--vehicle``'s profile
    (``models.vehicle.expert_config_for``; the policies fly it when it is their world scaled, else
    ``evaluate_to_dir`` refuses them), then with ``--set``/``--config``'s ``expert`` table put in;
    None with neither: ``evaluate_to_dir`` takes the first checkpoint's."""
    from ..config_overrides import updated
    from ..vehicle import expert_config_for, true_size_expert

    if not table and vehicle is None:
        return None
    if not policies:
        base = ExpertConfig()
    else:
        from ..policy.inference import PolicyPlanner

        first = PolicyPlanner.load(next(iter(policies.values())), backend=backend)  # type: ignore[arg-type]  # a --policy-backend choice
        base = true_size_expert(first.config.expert)
    if vehicle is not None:
        base = expert_config_for(vehicle, base)
    return updated(base, table, "expert") if table else base


def print_summary(doc: dict, out: Path) -> None:
    """A few lines per planner on stderr."""
    vehicle = f", vehicle {doc['vehicle']}" if "vehicle" in doc else ""  # an earlier run's has none
    print(f"noe evaluate: {doc['pairs']} pairs{vehicle} -> {out}/results.json, results.md, figures", file=sys.stderr)
    for name, row in doc["planners"].items():
        length, z, agl = (row.get(k) for k in ("avg_path_length_m", "avg_path_elevation_m",
                                                "avg_height_above_terrain_m"))
        print(f"  {name:>8}: length {_m(length)} m, mean z {_m(z)} m, above terrain {_m(agl)} m, "
              f"collision-free {row['collision_free']}/{doc['pairs']}, seen {_share(row.get('avg_exposure_share'))}, "
              f"{row['inference_ms_mean']:.1f} ms{_frame(row)}", file=sys.stderr)
    for name, by_guard in doc.get("closed_loop", {}).get("planners", {}).items():
        for guard, row in by_guard.items():
            print(f"  {name:>8} closed loop, guard {guard}: collision-free {row['collision_free']}/{doc['pairs']}, "
                  f"reached goal {row['reached_goal']}/{doc['pairs']}, above terrain "
                  f"{_m(row['avg_height_above_terrain_m'])} m", file=sys.stderr)
    for name, by_guard in doc.get("flown", {}).get("planners", {}).items():
        for guard, row in by_guard.items():
            print(f"  {name:>8} flown, guard {guard}: at goal {row['at_goal']}/{row['flights']}, strikes "
                  f"{row['strikes']}, interventions {row['interventions']}, above terrain {_m(row['mean_agl_m'])} m",
                  file=sys.stderr)


def _frame(row: dict) -> str:
    """Where a policy planned, when not on the terrain itself."""
    k = row.get("policy_scale", 1.0)
    return "" if k == 1.0 else f", planned in its world {row['policy_world']!r} scaled by 1/{k:.4g}"


def _m(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def _share(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.0f} %"


def run_reproduce(args: argparse.Namespace) -> int:
    from ..config import preset
    from ..config_overrides import overrides, updated
    from ..evaluation.reproduce import ReproduceSettings, reproduce
    from ..evaluation.runs import machine_cores
    from ..vehicle import load_vehicle

    check_budget(args.pairs, args.expert_time_s, args.workers)
    config = updated(preset(args.preset), overrides(args, REPRODUCE_SECTIONS, "reproduce"))
    settings = ReproduceSettings(config=config, out=args.out, workers=args.workers or machine_cores(),
                                 cluster=args.cluster, terrain_seed=args.terrain_seed, pairs=args.pairs,
                                 seed=args.seed, expert_time_s=args.expert_time_s, run_seed=args.run_seed,
                                 expert_cache=args.expert_cache,
                                 vehicle=None if args.vehicle is None else load_vehicle(args.vehicle))
    doc = reproduce(settings)
    print_summary(doc, args.out / "eval")
    return 0
