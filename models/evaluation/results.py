"""Table 1: per-pair results summarised per planner, written as ``results.json`` and ``results.md``.

``results.json`` is the form of docs/CONVENTIONS.md — ``{"pairs", "planners": {NAME: {avg_path_length_m,
avg_path_elevation_m, collision_free, inference_ms_mean, inference_ms_std, depth_error_m}}}`` — with
extra fields per planner (mean height above terrain, dynamic feasibility, planned count) and at the
top level (seed, terrain, the pairs, per-pair numbers) for anyone who wants to re-check a table.

Averages run over the pairs a planner answered with a path (``planned``); a policy always answers,
the expert may fail within its budget. ``collision_free`` counts answered pairs that never touch
the terrain, out of all pairs.

With ``--receding-horizon`` a second table, *closed loop*, flies each policy with the rollout of
``models.flight`` once per guard (``results.json``'s ``closed_loop``): collision-free, reached goal,
mean z and height above the terrain, dynamically infeasible share, plans per pair, and how often and
by how much the guard changed a plan. A raw (``none``) rollout stops where it first hits the
terrain, so its averages run over shorter paths.

Each planner's row names the vehicle judged (``vehicle``); a policy's also its training world and
the scale k it planned at (``policy_world``, ``policy_scale``: 1 on the terrain itself, k for a
vehicle that is its world with every length times k), and the onboard guard's calibration it flew
with (``onboard_calibration``: ``k_sigma``, ``confidence``, the step ``execute_m``, ``source``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from terrains.atomic import atomic_write_bytes
from terrains.elevation_map import ElevationMap

from ..config import TABLE_1_EXPERT_TIME_S, ExpertConfig
from ..flight import OnboardCalibration, RolloutConfig, calibration_beside
from ..flight.scaled import unscaled
from ..path import json_safe
from .exposure_study import OBSERVER_RADIUS_M, OBSERVERS_PER_PAIR, exposure_summary, exposure_vs_height
from .flown import Conditions, Flights, flown_document, flown_markdown
from .metrics import EvaluationPair, PairResult
from .runs import pair_margin_m, policy_scale, run_closed_loop, run_expert, run_policy, sample_pairs
from .statistics import paired_bootstrap

if TYPE_CHECKING:
    from ..policy.inference import PolicyBackend
    from ..vehicle import VehicleProfile

PAPER_TABLE: dict[str, dict[str, float]] = {
    "bc": {"avg_path_length_m": 51.701, "avg_path_elevation_m": 11.410},
    "ours": {"avg_path_length_m": 50.812, "avg_path_elevation_m": 8.592, "collision_free": 19,
             "depth_error_m": 1.82, "inference_ms_mean": 12.3, "inference_ms_std": 0.9},
}
"""The paper's Table 1 and Section 4.6 numbers (20 pairs, RTX 4090)."""
PAPER_PAIRS = 20
PAPER_TERRAIN_MEAN_Z_M = 18.41
"""The paper's terrain mean z: its absolute path elevations are relative to this datum."""


def _mean(values: list[float]) -> float:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def summarise(results: list[PairResult]) -> dict[str, Any]:
    """One planner's row of Table 1 (the documented fields first, extras after)."""
    planned = [r for r in results if len(r.path.positions) >= 2]
    times = [r.inference_ms for r in results]
    depth = [r.depth for r in results if r.depth is not None]
    row: dict[str, Any] = {
        "avg_path_length_m": _mean([r.metrics.length_m for r in planned]),
        "avg_path_elevation_m": _mean([r.metrics.mean_z_m for r in planned]),
        "collision_free": sum(r.collision_free for r in results),
        "inference_ms_mean": float(np.mean(times)) if times else float("nan"),
        "inference_ms_std": float(np.std(times)) if times else float("nan"),
        "depth_error_m": _mean([d.error_m for d in depth]) if depth else None,
        "planned": len(planned),
        "avg_height_above_terrain_m": _mean([r.metrics.mean_agl_m for r in planned]),
        "min_clearance_m": min((r.metrics.min_clearance_m for r in planned), default=float("nan")),
        "dynamic_infeasible_share": _mean([r.dynamic_infeasible_share for r in planned]),
        "avg_end_to_goal_m": _mean([r.end_to_goal_m for r in planned]),
        "avg_length_over_straight": _mean([r.length_over_straight for r in planned]),
        "depth_abs_rel": _mean([d.abs_rel for d in depth]) if depth else None,
        "depth_delta_1_25": _mean([d.delta_1_25 for d in depth]) if depth else None,
    }
    row.update(exposure_summary(planned))
    return row


def pair_row(r: PairResult) -> dict[str, Any]:
    """One planner on one pair, for ``results.json``'s ``per_pair``."""
    return {
        "pair": r.pair.index,
        "feasible": bool(r.path.feasible),
        "length_m": r.metrics.length_m,
        "mean_z_m": r.metrics.mean_z_m,
        "mean_agl_m": r.metrics.mean_agl_m,
        "min_clearance_m": r.metrics.min_clearance_m,
        "collision_free": r.collision_free,
        "dynamic_infeasible_share": r.dynamic_infeasible_share,
        "inference_ms": r.inference_ms,
        "exposure_share": r.metrics.exposure_share,
        "mean_observers": r.metrics.mean_observers,
        "end_to_goal_m": r.end_to_goal_m,
        "length_over_straight": r.length_over_straight,
        **({f"depth_{k}": v for k, v in asdict(r.depth).items()} if r.depth is not None else {}),
        **({"reason": r.path.reason} if r.path.reason else {}),
        **{k: v for k, v in r.extras.items() if isinstance(v, (bool, int, float, str))},
    }


COMPARED = (("planned_z", lambda r: r.metrics.mean_z_m), ("height_above_terrain", lambda r: r.metrics.mean_agl_m),
            ("length", lambda r: r.metrics.length_m))
"""Per-pair values ours is compared to BC on (``ours_vs_bc`` in ``results.json``)."""


def ours_vs_bc(by_planner: dict[str, list[PairResult]]) -> dict[str, Any] | None:
    """Paired bootstrap (95 %) of ours against BC on each of :data:`COMPARED`; None without both."""
    if "bc" not in by_planner or "ours" not in by_planner:
        return None
    out: dict[str, Any] = {}
    for name, value in COMPARED:
        per_pair = [np.array([value(r) if len(r.path.positions) >= 2 else np.nan for r in by_planner[p]]) for p in ("bc", "ours")]
        out[name] = asdict(paired_bootstrap(*per_pair))
    out["length_ratio"] = out["length"]["mean_b"] / out["length"]["mean_a"]
    return out


def results_document(by_planner: dict[str, list[PairResult]], pairs: list[EvaluationPair],
                     meta: dict[str, Any], planner_meta: dict[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """The whole ``results.json``, strict-JSON safe (NaN as null); ``planner_meta`` goes into each
    planner's row (the vehicle, a policy's world and scale)."""
    comparison = ours_vs_bc(by_planner)
    planner_meta = planner_meta or {}
    return json_safe({
        "pairs": len(pairs),
        "planners": {name: summarise(rs) | planner_meta.get(name, {}) for name, rs in by_planner.items()},
        **meta,
        **({"ours_vs_bc": comparison} if comparison else {}),
        "pair_list": [{"start": p.start.tolist(), "goal": p.goal.tolist(), "distance_m": p.distance_m,
                       "observers": [[o.x, o.y, o.height_m] for o in p.observers]} for p in pairs],
        "per_pair": {name: [pair_row(r) for r in rs] for name, rs in by_planner.items()},
    })


def summarise_closed_loop(results: list[PairResult]) -> dict[str, Any]:
    """One policy with one guard flown closed loop: Table 1's row plus goals reached and the guard's changes."""
    row = summarise(results)
    plans = sum(int(r.extras.get("plans", 0)) for r in results)
    changed = sum(int(r.extras.get("plans_changed", 0)) for r in results)
    row.update({
        "reached_goal": sum(bool(r.extras.get("reached_goal")) for r in results),
        "plans_per_pair": plans / len(results) if results else float("nan"),
        "guard_changed_share": changed / plans if plans else 0.0,
        "mean_height_added_m": _mean([float(r.extras.get("mean_height_added_m", 0.0)) for r in results]),
        "max_height_added_m": max((float(r.extras.get("max_height_added_m", 0.0)) for r in results), default=0.0),
    })
    return row


CLOSED_LOOP_HEAD = ("| planner | guard | collision-free | reached goal | mean z (m) | mean AGL (m) | dyn. infeasible "
                    "| plans / pair | plans changed by the guard | height added (m, mean / max) |")


def closed_loop_markdown(doc: dict[str, Any]) -> str:
    """The closed-loop table: each policy with each guard, the expert's one plan as the reference."""
    loop, pairs = doc["closed_loop"], doc["pairs"]
    lines = [CLOSED_LOOP_HEAD, "|" + " --- |" * 10]
    expert = doc["planners"].get("expert")
    if expert is not None:
        lines.append(f"| expert | – | {expert['collision_free']} / {pairs} | {expert['planned']} / {pairs} "
                     f"| {_fmt(expert['avg_path_elevation_m'], 2)} | {_fmt(expert['avg_height_above_terrain_m'], 2)} "
                     f"| {_fmt(expert['dynamic_infeasible_share'])} | 1 | – | – |")
    for name, by_guard in loop["planners"].items():
        for guard, row in by_guard.items():
            lines.append(
                f"| {name} | {guard} | {row['collision_free']} / {pairs} | {row['reached_goal']} / {pairs} "
                f"| {_fmt(row['avg_path_elevation_m'], 2)} | {_fmt(row['avg_height_above_terrain_m'], 2)} "
                f"| {_fmt(row['dynamic_infeasible_share'])} | {_fmt(row['plans_per_pair'], 1)} "
                f"| {100 * row['guard_changed_share']:.0f} % | {_fmt(row['mean_height_added_m'], 2)} / "
                f"{_fmt(row['max_height_added_m'], 2)} |")
    return "\n".join(lines + ["", _closed_loop_comparison(loop["planners"])]) + "\n"


def _closed_loop_comparison(planners: dict[str, dict[str, dict[str, Any]]]) -> str:
    """Ours against BC above the terrain, per guard."""
    if "bc" not in planners or "ours" not in planners:
        return "No bc/ours pair in this run: no closed-loop comparison."
    parts = []
    for guard in planners["ours"]:
        ours = planners["ours"][guard]["avg_height_above_terrain_m"]
        bc = planners["bc"].get(guard, {}).get("avg_height_above_terrain_m")
        if ours is None or bc is None or not bc:
            continue
        parts.append(f"{guard}: ours {ours:.2f} m vs BC {bc:.2f} m ({100 * (bc - ours) / bc:.1f} % lower)")
    return "Above the terrain, closed loop — " + "; ".join(parts) + "." if parts else ""


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "–"
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


ROWS = (
    ("Average path length (m)", "avg_path_length_m", 3),
    ("Average path elevation, planned z (m)", "avg_path_elevation_m", 3),
    ("Mean height above terrain (m)", "avg_height_above_terrain_m", 3),
    ("Collision-free pairs", "collision_free", 0),
    ("End of path to goal, horizontal (m)", "avg_end_to_goal_m", 2),
    ("Path length / straight distance", "avg_length_over_straight", 3),
    ("Depth error (m)", "depth_error_m", 2),
    ("Depth AbsRel", "depth_abs_rel", 3),
    ("Depth δ < 1.25", "depth_delta_1_25", 3),
    ("Inference / planning time (ms)", "inference_ms_mean", 1),
    ("Dynamically infeasible segments (share)", "dynamic_infeasible_share", 3),
    (f"Exposure: share of length seen ({OBSERVERS_PER_PAIR} observers within {OBSERVER_RADIUS_M:g} m)",
     "avg_exposure_share", 3),
    ("Observers seeing the path (mean)", "avg_observers_seeing", 2),
)


def results_markdown(doc: dict[str, Any]) -> str:
    """Table 1: the paper's BC and ours beside every planner of this run."""
    names = list(doc["planners"])
    head = "| metric | paper BC | paper ours | " + " | ".join(names) + " |"
    lines = [head, "|" + " --- |" * (3 + len(names))]
    for label, key, digits in ROWS:
        cells = [_paper_cell(p, key, digits) for p in ("bc", "ours")]
        for name in names:
            row = doc["planners"][name]
            value = row.get(key)
            if key == "collision_free":
                cells.append(f"{value} / {doc['pairs']}")
            elif key == "inference_ms_mean":
                cells.append(f"{_fmt(value, 1)} ± {_fmt(row['inference_ms_std'], 1)}")
            else:
                cells.append(_fmt(value, digits))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines += ["", _comparison(doc), "", _exposure_sentence(doc), "", _vehicle_sentence(doc), "",
              f"{doc['pairs']} pairs, seed {doc.get('seed')}; terrain mean z {_fmt(doc.get('terrain_mean_z_m'), 2)} m "
              f"(paper: {PAPER_TERRAIN_MEAN_Z_M} m), mean slope {_fmt(doc.get('terrain_mean_slope_deg'), 1)} deg. Paper's times are on an RTX 4090, ours on this machine's CPU; "
              "the expert's time is its planning budget spent."]
    return "\n".join(lines) + "\n"


def _vehicle_sentence(doc: dict[str, Any]) -> str:
    """Which vehicle was evaluated, and which policies planned in a scaled copy of their world."""
    vehicle = doc.get("vehicle", "paper")
    frames: dict[tuple[str, float], list[str]] = {}
    for name, row in doc["planners"].items():
        if not unscaled(row.get("policy_scale", 1.0)):
            frames.setdefault((row["policy_world"], row["policy_scale"]), []).append(name)
    if not frames:
        return f"Vehicle {vehicle}: every planner plans on this terrain with its limits."
    worlds = "; ".join(f"{' and '.join(names)} in {'its' if len(names) == 1 else 'their'} world {world!r} scaled by "
                       f"1/{k:.4g} (the terrain divided by {k:.4g} and rendered there, the paths multiplied back)"
                       for (world, k), names in frames.items())
    return (f"Vehicle {vehicle}: the expert plans at true size; {worlds}. Every figure is measured at true size "
            f"against {vehicle}'s limits and band.")


def _paper_cell(planner: str, key: str, digits: int) -> str:
    value = PAPER_TABLE[planner].get(key)
    if value is None:
        return "–"
    if key == "collision_free":
        return f"{value} / {PAPER_PAIRS}"
    if key == "inference_ms_mean":
        return f"{value} ± {PAPER_TABLE[planner]['inference_ms_std']}"
    return _fmt(float(value), digits)


def _comparison(doc: dict[str, Any]) -> str:
    """The claim under test in one sentence: does ours fly lower than BC?"""
    rows = doc["planners"]
    if "bc" not in rows or "ours" not in rows:
        return "No bc/ours pair in this run: the paper's claim (ours 24.7 % lower than BC) is not tested."
    z_bc, z_ours = rows["bc"]["avg_path_elevation_m"], rows["ours"]["avg_path_elevation_m"]
    agl_bc, agl_ours = rows["bc"]["avg_height_above_terrain_m"], rows["ours"]["avg_height_above_terrain_m"]
    if None in (z_bc, z_ours, agl_bc, agl_ours):
        return "bc or ours planned no path: no comparison."
    lower = 100.0 * (z_bc - z_ours) / z_bc
    verdict = f"{lower:.1f} % lower" if lower >= 0 else f"{-lower:.1f} % higher"
    text = (f"Ours vs BC: mean planned z {verdict} (paper: 24.7 % lower); "
            f"height above terrain {agl_ours:.2f} m vs {agl_bc:.2f} m.")
    paired = doc.get("ours_vs_bc")
    if paired:
        z, agl = paired["planned_z"], paired["height_above_terrain"]
        text += (f" Paired 95 % bootstrap intervals over {z['n']} pairs: planned z "
                 f"{_fmt(z['lower_pct_ci'][0], 1)} to {_fmt(z['lower_pct_ci'][1], 1)} % lower "
                 f"({_fmt(z['difference_ci'][0], 2)} to {_fmt(z['difference_ci'][1], 2)} m), height above terrain "
                 f"{_fmt(agl['lower_pct_ci'][0], 1)} to {_fmt(agl['lower_pct_ci'][1], 1)} % lower; "
                 f"length ours / BC {_fmt(paired['length_ratio'], 2)}.")
    return text


def _exposure_sentence(doc: dict[str, Any]) -> str:
    """Does flying lower hide the vehicle? The correlations of height above terrain with being seen."""
    rel = doc.get("exposure_vs_height") or {}
    if not rel.get("samples"):
        return "No observers in this run: exposure is not measured."

    def r(key: str) -> str:
        return "–" if rel.get(key) is None else f"{rel[key]:.2f}"

    bins = ", ".join(f"{b['agl_m'][0]:g}-{b['agl_m'][1]:g} m: {b['seen_share']:.2f}" for b in rel["seen_share_by_height"])
    shares = f" Share seen by height: {bins}." if bins else ""
    return (f"Does flying lower hide the vehicle? Over {rel['samples']} samples of {rel['paths']} paths, height "
            f"above terrain against being seen: r = {r('sample_pearson_r')} (point-biserial); across paths, mean "
            f"height against exposure: Pearson {r('path_pearson_r')}, Spearman {r('path_spearman_r')} "
            f"(– where every sample or path is seen alike).{shares}")


def write_results(out_dir: Path, doc: dict[str, Any]) -> tuple[Path, Path]:
    """Write ``results.md``, then ``results.json``, each atomically: a ``results.json`` that exists is
    a complete evaluation (``noe reproduce`` skips the stage on it)."""
    json_path, md_path = out_dir / "results.json", out_dir / "results.md"
    text = "# Evaluation (paper Table 1)\n\n" + results_markdown(doc)
    if doc.get("closed_loop"):
        text += "\n## Closed loop (receding horizon, per guard)\n\n" + closed_loop_markdown(doc)
    if doc.get("flown"):
        text += "\n## Flown (fixed-wing model, gatekeeper commits)\n\n" + flown_markdown(doc, doc["pairs"])
    atomic_write_bytes(md_path, text.encode())
    atomic_write_bytes(json_path, (json.dumps(doc, indent=2) + "\n").encode())
    return json_path, md_path


def evaluate_to_dir(emap: ElevationMap, policies: dict[str, Path], out_dir: Path, *, pairs: int = 20,
                    seed: int = 0, expert_time_s: float = TABLE_1_EXPERT_TIME_S, guards: tuple[str, ...] = (),
                    rollout: RolloutConfig | None = None, expert_config: ExpertConfig | None = None,
                    distance_m: tuple[float, float] = (50.0, 100.0), policy_backend: PolicyBackend = "onnx",
                    expert_iterations: int | None = None, workers: int = 1,
                    cluster: str | None = None, expert_cache: Path | None = None,
                    fly: Conditions | None = None, vehicle: VehicleProfile | None = None,
                    onboard_calibration: OnboardCalibration | None = None) -> dict[str, Any]:
    """``noe evaluate``: the expert and every policy on the same pairs; results and figures into ``out_dir``.

    The expert's configuration (layers, Dubins limits) comes from the first checkpoint, so the pairs
    and the feasibility check use the limits the policy was trained under. ``policy_backend``
    runs the checkpoints on onnxruntime (as ``noe serve`` does) or torch. The expert's pairs run
    on ``workers`` local processes or the Dask cluster at ``cluster`` (:func:`.runs.run_expert`);
    the policies run here, one after the other. ``guards`` (``none``, ``onboard``, ``map``) adds
    the closed-loop table, each policy flown once per guard. With ``expert_cache`` (a file,
    :mod:`models.evaluation.expert_cache`) the expert's answers are read from it when it holds these
    pairs with this configuration, budget and seed, and written to it otherwise. ``fly`` adds the
    flown table (:mod:`.flown`): the expert and each policy, per guard (map and onboard when no
    ``guards`` are given), flown by the fixed-wing model with gatekeeper commits in those conditions.
    ``vehicle`` (``expert_config`` is then its expert's) may be a policy's training world with every
    length times k: the policy plans in that world's frame, over the terrain divided by k, and is
    judged at true size (:mod:`.runs`); a vehicle that is no scaled copy of it is refused. Checkpoints
    trained in a vehicle's world scaled down (``noe reproduce --vehicle``) are that vehicle's by default.
    ``onboard_calibration`` is the onboard guard's error model and margin in the closed-loop and flown
    tables for every policy (default: each checkpoint's own pair's,
    :func:`models.flight.calibration_beside`); each policy's row names the one it flew with.
    """
    from tqdm import tqdm

    from terrains import terrain_id
    from terrains.rendering import TerrainRenderer

    from ..policy.inference import PolicyPlanner
    from ..vehicle import load_vehicle, scaled_terrain, training_world, true_size_expert
    from .figures import write_closed_loop_figures, write_figures

    loaded = {name: PolicyPlanner.load(ckpt, backend=policy_backend) for name, ckpt in policies.items()}
    first = next(iter(loaded.values()), None)
    if vehicle is None and first is not None and first.config.expert.vehicle_scale != 1:
        vehicle = load_vehicle(first.config.expert.vehicle)  # trained in its world scaled down: that vehicle
    scales = {name: policy_scale(name, policy.config, vehicle) for name, policy in loaded.items()}
    expert = expert_config or (true_size_expert(first.config.expert) if first is not None else ExpertConfig())
    pair_list = sample_pairs(emap, pairs, seed, expert=expert, min_distance_m=distance_m[0],
                             max_distance_m=distance_m[1], margin_m=pair_margin_m(vehicle),
                             observers=OBSERVERS_PER_PAIR)
    runs: dict[str, list[PairResult]] = {}
    closed: dict[str, dict[str, list[PairResult]]] = {}
    flown: dict[str, dict[str, list[Any]]] = {}
    calibrations = {name: onboard_calibration or calibration_beside(path) for name, path in policies.items()}
    flights = Flights(emap, expert, fly) if fly is not None else None
    fly_guards = (guards or ("map", "onboard")) if fly is not None else ()
    total = pairs * (1 + len(loaded) * (1 + len(guards) + len(fly_guards)) + (fly is not None))
    with tqdm(total=total, desc="evaluate", unit="pair") as bar:
        bar.set_postfix_str("expert")  # first: an unreachable cluster is reported before any other work
        runs["expert"] = _expert_results(emap, pair_list, expert, expert_time_s, seed, expert_cache, bar.update,
                                         iterations=expert_iterations, workers=workers, cluster=cluster)
        for name, policy in loaded.items():
            bar.set_postfix_str(name)
            k = scales[name]
            renderer = TerrainRenderer(emap if unscaled(k) else scaled_terrain(emap, k), policy.config.camera)
            try:
                runs[name] = run_policy(name, policy, renderer, emap, pair_list, expert, k=k, progress=bar.update)
                for guard in guards:
                    bar.set_postfix_str(f"{name}, closed loop, guard {guard}")
                    closed.setdefault(name, {})[guard] = run_closed_loop(
                        name, policy, renderer, emap, pair_list, expert, guard,  # type: ignore[arg-type]
                        config=rollout, k=k, calibration=calibrations[name], progress=bar.update)
                if flights is not None:
                    for guard in fly_guards:
                        bar.set_postfix_str(f"{name}, flown, guard {guard}")
                        flown.setdefault(name, {})[guard] = flights.fly_policy(
                            name, policy, renderer, pair_list, guard, k=k,  # type: ignore[arg-type]
                            calibration=calibrations[name], progress=bar.update)
            finally:
                renderer.close()
        if flights is not None:
            bar.set_postfix_str("expert, flown")
            flown["expert"] = {"-": flights.fly_expert(runs["expert"], progress=bar.update)}
    meta = {"seed": seed, "terrain_id": terrain_id(emap), "terrain_size_m": list(emap.size_m),
            "terrain_mean_z_m": emap.z_mean, "terrain_mean_slope_deg": float(np.degrees(emap.slope_rad).mean()),
            "expert_time_s": expert_time_s,
            "expert_iterations": expert_iterations, "distance_m": list(distance_m),
            "checkpoints": {name: str(p) for name, p in policies.items()},
            "vehicle": expert.vehicle, "exposure_vs_height": exposure_vs_height(emap, runs)}
    doc = results_document(runs, pair_list, meta, {"expert": {"vehicle": expert.vehicle}} | {
        name: {"vehicle": expert.vehicle, "policy_world": training_world(loaded[name].config).name,
               "policy_scale": k,
               "onboard_calibration": {"k_sigma": calibrations[name].k_sigma,
                                       "confidence": calibrations[name].confidence,
                                       "execute_m": calibrations[name].execute_m,
                                       "source": calibrations[name].source}}
        for name, k in scales.items()})
    if closed:
        doc["closed_loop"] = closed_loop_document(closed, rollout or RolloutConfig())
    if fly is not None:
        doc["flown"] = flown_document(flown, fly)
    write_figures(emap, runs, out_dir, log_depth_scales={n: p.config.data.log_depth_scale for n, p in loaded.items()})
    if closed:
        write_closed_loop_figures(emap, closed, out_dir)
    write_results(out_dir, doc)  # last: its presence says the whole evaluation is there
    return doc


def closed_loop_document(closed: dict[str, dict[str, list[PairResult]]], rollout: RolloutConfig) -> dict[str, Any]:
    """``results.json``'s ``closed_loop``: per policy and guard the summary, and the per-pair rows."""
    return json_safe({
        "rollout": asdict(rollout),
        "guards": list(next(iter(closed.values()))),
        "planners": {name: {guard: summarise_closed_loop(rs) for guard, rs in by_guard.items()}
                     for name, by_guard in closed.items()},
        "per_pair": {f"{name}/{guard}": [pair_row(r) for r in rs]
                     for name, by_guard in closed.items() for guard, rs in by_guard.items()},
    })


def _expert_results(emap: ElevationMap, pairs: list[EvaluationPair], expert: ExpertConfig, time_s: float, seed: int,
                    cache: Path | None, progress: Callable[..., object], **where: Any) -> list[PairResult]:
    """The expert on ``pairs`` (``where``: :func:`.runs.run_expert`'s iterations, workers and cluster):
    from ``cache`` when it holds them, else planned (and then cached)."""
    from .expert_cache import cache_key, load_expert, store_expert

    if cache is None:
        return run_expert(emap, pairs, expert, time_s=time_s, seed=seed, progress=progress, **where)
    key = cache_key(emap, pairs, expert, time_s, seed)
    results = load_expert(cache, key, emap, pairs, expert)
    if results is not None:
        progress(len(results))
        return results
    results = run_expert(emap, pairs, expert, time_s=time_s, seed=seed, progress=progress, **where)
    store_expert(cache, key, results)
    return results
