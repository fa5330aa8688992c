"""The lite training study (issue 18): which lever makes ``ours`` fly lower than BC, measured alike.

    .venv/bin/python tests/bench/study_lite.py train ROW [ROW ...] [--method bc|ours]   # train a row's policies
    .venv/bin/python tests/bench/study_lite.py evaluate ROW [--set table1|seeds100|terrain7|dem|coast|dem_relief30]
    .venv/bin/python tests/bench/study_lite.py table                  # the ablation table (markdown) and figure
    .venv/bin/python tests/bench/study_lite.py reproductions          # the lite reproductions per recipe: mean, range
    .venv/bin/python tests/bench/study_lite.py frontier --set seeds300 # every evaluated row: height lead against safety

Every row trains on one deterministic dataset (``noe collect ... --expert-iterations 2000
--sample-step-m 2.5``, collected once: ``--data``), seen through a view that keeps its first
``trajectories`` paths and every ``thin``-th sample of each (thin 4 = the paper's one sample every
10 m), and is evaluated by ``noe evaluate``'s library function on the same pairs with the
expert's answers cached (``--expert-cache``), so a row costs only its training and the policies'
plans. A row whose only change is in ``ours``' loss reuses its parent's BC (``bc_from``), and a row
with a depth stage takes it from the row that trained it (``depth_from``): those parts are
identical by construction (tested in ``tests/models/policy/test_training.py``).

Outputs under ``--root`` (default ``runs/study``): ``ROW/bc.pt``, ``ROW/ours.pt``, ``ROW/train-METHODS.json``
and ``ROW/eval-SET/results.json``; ``table`` writes ``table.md`` and ``ablation.png`` there, ``frontier``
``frontier-SET.png`` (every ``*/eval-SET`` under the root, rows of this file or not).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from models.config import NoeConfig, TrainConfig, preset  # noqa: E402
from models.policy import network  # noqa: E402,F401  torchvision before any GL context


@dataclass(frozen=True)
class Row:
    """One variant of the study."""

    label: str
    """What changes against its parent, as the table shows it."""
    trajectories: int = 200
    """Expert paths of the dataset used (its first ones)."""
    thin: int = 2
    """Keep every thin-th sample of a path (the dataset has one every 2.5 m: 2 = every 5 m)."""
    train: dict[str, Any] = field(default_factory=dict)
    """TrainConfig fields changed from the lite preset."""
    policy: dict[str, Any] = field(default_factory=dict)
    """PolicyConfig fields changed from the lite preset."""
    bc_from: str | None = None
    """Row whose BC this row shares (its change concerns ours only)."""
    depth_from: str | None = None
    """Row whose BC checkpoint supplies the depth stage (default: this row's own BC)."""
    checkpoints: str | None = None
    """A directory with ready ``bc.pt`` and ``ours.pt`` to evaluate instead of training."""
    data: str | tuple[str, ...] | None = None
    """A whole dataset to train on as it is (a reproduction's, so that its BC and depth stage can be
    shared), or several of other terrains trained as one; None: the study dataset's view
    (``trajectories``, ``thin``)."""


BASE_TRAIN = TrainConfig(epochs=30, lr=1e-3)
"""The lite training configuration before this study; every row changes it explicitly."""
JOINT = {"epochs": 10}
STAGED = {"depth_epochs": 15, "epochs": 10, "stop_gradient_xy": True}
ROWS: dict[str, Row] = {
    "shipped": Row("shipped before this study (200 paths on a time budget, 10 m samples, 30 epochs joint)",
                   checkpoints="runs/shipped-8ab3c70"),  # git show 8ab3c70:models/checkpoints/{bc,ours}.pt
    "probe_depth": Row("probe: depth stage alone on 120 paths", trajectories=120, train={"depth_epochs": 6, "epochs": 1}),
    "joint": Row("paper's lite recipe: joint training, terrain lookup moves x, y, dz_des 6 m", train=JOINT),
    "sg": Row("+ stop-gradient on x, y in L_elevation, L_terrain", train={**JOINT, "stop_gradient_xy": True},
              bc_from="joint"),
    "depth": Row("+ depth stage (15 epochs of L_depth), then frozen", train=STAGED),
    "depth_nosg": Row("depth stage, without the stop-gradient", train={**STAGED, "stop_gradient_xy": False},
                      bc_from="depth", depth_from="depth"),
    "dz4": Row("+ dz_des 4 m", train={**STAGED, "dz_des_m": 4.0}, bc_from="depth", depth_from="depth"),
    "dz3": Row("+ dz_des 3 m", train={**STAGED, "dz_des_m": 3.0}, bc_from="depth", depth_from="depth"),
    "seg4": Row("+ L_terrain inside the segments (4 points each), dz_des 4 m",
                train={**STAGED, "dz_des_m": 4.0, "terrain_samples_per_segment": 4}, bc_from="depth",
                depth_from="depth"),
    "seg3": Row("+ L_terrain inside the segments (4 points each), dz_des 3 m",
                train={**STAGED, "dz_des_m": 3.0, "terrain_samples_per_segment": 4}, bc_from="depth",
                depth_from="depth"),
    "seg4_txy": Row("seg4, but L_terrain may move x, y (L_elevation still z only)",
                    train={**STAGED, "dz_des_m": 4.0, "terrain_samples_per_segment": 4, "terrain_moves_xy": True},
                    bc_from="depth", depth_from="depth"),
    "ep20": Row("seg4 + 20 joint epochs (bc too)", train={**STAGED, "dz_des_m": 4.0,
                                                           "terrain_samples_per_segment": 4, "epochs": 20},
                depth_from="depth"),
    "aug": Row("+ colour jitter 0.2, pose noise 0.02 rad", train={**STAGED, "colour_jitter": 0.2,
                                                                   "pose_noise_rad": 0.02}, depth_from="depth"),
}
REPRODUCTIONS = ("lite0", "lite1", "lite2")
"""``noe reproduce --preset lite --trajectories 300 --run-seed N --out runs/repro/seedN`` for N = 0, 1, 2:
the recipe of 2026-12-18 (300 paths; the preset has 1,200 since 2026-12-20), three independent runs
(collection and training seeded by N)."""
ROWS |= {name: Row(f"noe reproduce --preset lite --trajectories 300 --run-seed {n}", checkpoints=f"runs/repro/seed{n}")
         for n, name in enumerate(REPRODUCTIONS)}
LITE = {"epochs": 20, "depth_epochs": 15, "stop_gradient_xy": True, "dz_des_m": 4.0, "terrain_samples_per_segment": 4}
"""The lite preset's training until 2026-12-21, as a row's change from ``BASE_TRAIN`` (the rows that
use it keep meaning what they measured; the preset now is steep4_r3's: ``LITE`` + the radius)."""
REPRO_DATA = "runs/repro/seed0/dataset"
"""Run seed 0's dataset (``noe reproduce --preset lite --trajectories 300 --run-seed 0``: 300 paths, a sample every 5 m)."""
STEEP4_DATA = ("runs/repro/t1200full/dataset", "runs/steep/data_steep4")
"""The shipped run's 1,200 paths and 600 on the steep generated terrain (docs/evaluation.md)."""


def on_steep4(label: str, **train: Any) -> Row:
    """A row that changes only ours' loss on steep4's data: steep4's BC and depth stage."""
    return Row(f"{label} (ours only; steep4's BC and depth stage)", train={**LITE, **train}, data=STEEP4_DATA,
               bc_from="steep4", depth_from="steep4")


ROWS |= {
    "lite0b": Row("the lite recipe trained again on run seed 0's dataset (the baseline of the rows below)",
                  train=LITE, data=REPRO_DATA),
    "below4": Row("lite0b + L_elevation counts waypoints below dz_des 4x (expectile 0.8)",
                  train={**LITE, "elevation_below_weight": 4.0}, data=REPRO_DATA, bc_from="lite0b",
                  depth_from="lite0b"),
    "below4_dz25": Row("lite0b + below 4x, dz_des 2.5 m", train={**LITE, "elevation_below_weight": 4.0, "dz_des_m": 2.5},
                       data=REPRO_DATA, bc_from="lite0b", depth_from="lite0b"),
    "below4_dz15": Row("lite0b + below 4x, dz_des 1.5 m", train={**LITE, "elevation_below_weight": 4.0, "dz_des_m": 1.5},
                       data=REPRO_DATA, bc_from="lite0b", depth_from="lite0b"),
    "below9_dz15": Row("lite0b + below 9x (expectile 0.9), dz_des 1.5 m",
                       train={**LITE, "elevation_below_weight": 9.0, "dz_des_m": 1.5},
                       data=REPRO_DATA, bc_from="lite0b", depth_from="lite0b"),
    "lite0_quadtree": Row("the shipped checkpoints (lite0) on images of the quadtree scene (issue 13)",
                          checkpoints="runs/repro/seed0"),
    "traj1200": Row("noe reproduce --preset lite --trajectories 1200 --depth-epochs 4 --epochs 5 "
                    "(4x the paths at the lite preset's training steps)", checkpoints="runs/repro/traj1200"),
    "traj1200_full": Row("noe reproduce --preset lite --trajectories 1200 (traj1200's paths, the preset's 15 + 20 "
                         "epochs)", checkpoints="runs/repro/t1200full"),
    "traj1200_dz3": Row("traj1200_full + dz_des 3 m (ours only; its BC and depth stage)", train={**LITE, "dz_des_m": 3.0},
                        data="runs/repro/t1200full/dataset", bc_from="traj1200_full", depth_from="traj1200_full"),
    "lite1_1200": Row("noe reproduce --preset lite --run-seed 1 (the 1,200-path preset, an independent run)",
                      checkpoints="runs/repro/seed1_1200"),
    "lite2_1200": Row("noe reproduce --preset lite --run-seed 2 (the 1,200-path preset, a third independent run)",
                      checkpoints="runs/repro/seed2_1200"),
    "lite1_steep": Row("noe reproduce --preset lite --run-seed 1 (the preset since 2026-12-21: + 600 paths on a steep "
                       "terrain, clearance radius 3 m, dz_des 2.5 m; run seed 0 is steep4_r3)",
                       checkpoints="runs/repro/seed1_steep"),
    "lite2_steep": Row("noe reproduce --preset lite --run-seed 2 (the preset since 2026-12-21, a third independent run)",
                       checkpoints="runs/repro/seed2_steep"),
    "lite3_steep": Row("noe reproduce --preset lite --run-seed 3 (the preset since 2026-12-21, a fourth run, timed in "
                       "one piece from an empty run directory)", checkpoints="runs/repro/seed3_steep"),
    "multi3": Row("traj1200_full's paths + 400 on generated terrain seed 3 + 400 on a real coast DEM, trained as one",
                  train=LITE, data=("runs/repro/t1200full/dataset", "runs/multi/data_terrain3", "runs/multi/data_coast")),
    "steep4": Row("traj1200_full's paths + 600 on a steep generated terrain (seed 4, 140 m relief, mean slope 30.6 deg "
                  "like the real DEM's 31.4), trained as one", train=LITE, data=STEEP4_DATA),
    "steep4_r5": on_steep4("steep4 + clearance radius 5 m, dz_des 2.5 m: L_elevation, L_terrain clear the highest "
                           "ground within 5 m (on the default terrain 1.6 m above the ground under the waypoint on "
                           "average, on the DEM 3.1 m)", clearance_radius_m=5.0, dz_des_m=2.5),
    "steep4_r5_dz15": on_steep4("steep4_r5 at dz_des 1.5 m", clearance_radius_m=5.0, dz_des_m=1.5),
    "steep4_r3": on_steep4("steep4_r5 with a clearance radius of 3 m", clearance_radius_m=3.0, dz_des_m=2.5),
    "steep4_wd": Row("steep4_r3's recipe with a depth branch of twice the widths (32-256) and training in bfloat16 "
                     "(its own BC and depth stage)", train={**LITE, "clearance_radius_m": 3.0, "dz_des_m": 2.5,
                                                           "precision": "bfloat16"},
                     policy={"depth_widths": (32, 64, 128, 256)}, data=STEEP4_DATA),
    "steep4_wd_dz15": Row("steep4_wd at dz_des 1.5 m (ours only; steep4_wd's BC and depth stage)",
                          train={**LITE, "clearance_radius_m": 3.0, "dz_des_m": 1.5, "precision": "bfloat16"},
                          policy={"depth_widths": (32, 64, 128, 256)}, data=STEEP4_DATA, bc_from="steep4_wd",
                          depth_from="steep4_wd"),
    "steep4_r4_dz2": on_steep4("steep4 + clearance radius 4 m, dz_des 2 m (between steep4_r3 and steep4_r5_dz15)",
                               clearance_radius_m=4.0, dz_des_m=2.0),
    "r5": Row("traj1200_full + clearance radius 5 m, dz_des 2.5 m (the default terrain's paths only; ours only, "
              "traj1200_full's BC and depth stage)", train={**LITE, "clearance_radius_m": 5.0, "dz_des_m": 2.5},
              data="runs/repro/t1200full/dataset", bc_from="traj1200_full", depth_from="traj1200_full"),
}


def data_view(root: Path, trajectories: int, thin: int):
    """The study dataset's first ``trajectories`` paths, every ``thin``-th sample of each."""
    import torch

    from models.data.dataset import NoeDataset

    class View(torch.utils.data.Dataset):
        def __init__(self) -> None:
            base = NoeDataset(root)
            keep = np.flatnonzero((base.sample_trajectories < trajectories) & (base._rows % thin == 0))
            if base.sample_trajectories.max() + 1 < trajectories:
                raise SystemExit(f"{root} holds {base.sample_trajectories.max() + 1} paths, not {trajectories}")
            self.base, self.keep = base, keep
            self.terrains, self.terrain_id = base.terrains, base.terrain_id
            used = hashlib.sha256((root / "meta.json").read_bytes())  # this view's files only: the base grows
            for file, n in zip(base.files, np.bincount(base.sample_trajectories[keep]), strict=False):
                used.update(f"{file.name}:{n};".encode())
            self.dataset_id = f"{used.hexdigest()[:12]}:{trajectories}:{thin}"
            self.sample_trajectories = base.sample_trajectories[keep]
            step = base.config.data.sample_every_m * thin
            self.config = replace(base.config, data=replace(base.config.data, sample_step_m=step,
                                                            trajectories=trajectories))

        def __len__(self) -> int:
            return len(self.keep)

        def __getitem__(self, i: int):
            return self.base[int(self.keep[i])]

    return View()


def row_config(view, row: Row) -> NoeConfig:
    return replace(view.config, preset="lite", policy=replace(preset("lite").policy, **row.policy),
                   train=replace(BASE_TRAIN, **row.train))


def bc_checkpoint(name: str, args: argparse.Namespace) -> Path:
    """Row ``name``'s BC: its ready checkpoints' or the one it trained."""
    ready = ROWS[name].checkpoints
    return Path(ready) / "bc.pt" if ready else args.root / name / "bc.pt"


def train_row(name: str, args: argparse.Namespace) -> None:
    from models.data.dataset import training_dataset
    from models.evaluation.reproduce import stage_train_both
    from models.policy.training import fit

    row = ROWS[name]
    data = (row.data,) if isinstance(row.data, str) else row.data
    view = training_dataset(data) if data else data_view(args.data, row.trajectories, row.thin)
    config = row_config(view, row)
    out = args.root / name
    out.mkdir(parents=True, exist_ok=True)
    log = {"row": name, "samples": len(view), "config": config.to_dict(), "seconds": {}}
    methods = list(args.methods)
    if data and config.train.depth_epochs and not (row.bc_from or row.depth_from) and len(methods) == 2:
        t0 = time.perf_counter()  # as noe reproduce trains: the depth stage on both cores, then bc and ours side by side
        stage_train_both([Path(d) for d in data], config, {m: out / f"{m}.pt" for m in methods})
        log["seconds"]["bc and ours"] = time.perf_counter() - t0
        methods = []
    for method in methods:
        ckpt = out / f"{method}.pt"
        if method == "bc" and row.bc_from:
            log["seconds"]["bc"] = 0.0
            continue
        depth_from = None
        if config.train.depth_epochs and (method == "ours" or row.depth_from):
            depth_from = bc_checkpoint(row.depth_from or name, args)
        t0 = time.perf_counter()
        fit(view, config, method=method, out=ckpt, resume=ckpt.is_file(), depth_from=depth_from)
        log["seconds"][method] = time.perf_counter() - t0
        print(f"study: {name} {method} trained in {log['seconds'][method]:.0f} s on {len(view)} samples",
              file=sys.stderr)
    (out / f"train-{'-'.join(args.methods)}.json").write_text(json.dumps(log, indent=1))


EVAL_SETS = {
    "table1": {"terrain": None, "pairs": 20, "seed": 0},
    "seeds100": {"terrain": None, "pairs": 100, "seed": 1},
    "terrain7": {"terrain": "runs/terrain7.tif", "pairs": 20, "seed": 0},
    "dem": {"terrain": "runs/jacksboro.tif", "pairs": 20, "seed": 0},
    "coast": {"terrain": "runs/multi/coast.tif", "pairs": 20, "seed": 0},
    "dem_relief30": {"terrain": "runs/jacksboro_relief30.tif", "pairs": 20, "seed": 0},
    "seeds300": {"terrain": None, "pairs": 300, "seed": 2},
}
"""Where a row is evaluated: (a) the Table-1 pairs, (b) 100 pairs of another seed, (c) unseen terrains.
Diagnostics: ``coast`` is the real DEM that row multi3 trained on (its evaluation pairs lie outside the
training quarter); ``dem_relief30`` is the real DEM rescaled to 30 m of relief, half the slopes, about
those of the generated terrains. ``seeds300`` tells rows apart that differ by a few pairs of 100."""


def evaluate_row(name: str, args: argparse.Namespace) -> None:
    from models.evaluation.results import evaluate_to_dir
    from terrains import default_terrain, load_terrain

    row = ROWS[name]
    spec = EVAL_SETS[args.set]
    emap = default_terrain() if spec["terrain"] is None else load_terrain(spec["terrain"])
    if row.checkpoints:
        policies = {m: Path(row.checkpoints) / f"{m}.pt" for m in ("bc", "ours")}
    else:
        policies = {"bc": bc_checkpoint(row.bc_from or name, args), "ours": args.root / name / "ours.pt"}
    t0 = time.perf_counter()
    doc = evaluate_to_dir(emap, policies, args.root / name / f"eval-{args.set}", pairs=spec["pairs"],
                          seed=spec["seed"], expert_time_s=10.0, expert_cache=args.root / "expert_cache.json",
                          workers=args.workers)
    c = doc["ours_vs_bc"]
    print(f"study: {name} on {args.set} in {time.perf_counter() - t0:.0f} s: planned z "
          f"{c['planned_z']['lower_pct']:.1f} % lower, AGL {c['height_above_terrain']['lower_pct']:.1f} % lower, "
          f"length ratio {c['length_ratio']:.2f}", file=sys.stderr)


def row_summary(doc: dict[str, Any]) -> dict[str, Any]:
    """The figures of one evaluation the ablation table shows."""
    bc, ours, c = doc["planners"]["bc"], doc["planners"]["ours"], doc["ours_vs_bc"]
    return {
        "pairs": doc["pairs"], "z_bc": bc["avg_path_elevation_m"], "z_ours": ours["avg_path_elevation_m"],
        "z_lower_pct": c["planned_z"]["lower_pct"], "z_lower_ci": c["planned_z"]["lower_pct_ci"],
        "agl_bc": bc["avg_height_above_terrain_m"], "agl_ours": ours["avg_height_above_terrain_m"],
        "agl_lower_pct": c["height_above_terrain"]["lower_pct"], "agl_lower_ci": c["height_above_terrain"]["lower_pct_ci"],
        "length_ratio": c["length_ratio"], "end_bc": bc["avg_end_to_goal_m"], "end_ours": ours["avg_end_to_goal_m"],
        "free_bc": bc["collision_free"], "free_ours": ours["collision_free"],
        "abs_rel": ours["depth_abs_rel"], "delta": ours["depth_delta_1_25"], "depth_m": ours["depth_error_m"],
    }


def table(args: argparse.Namespace) -> None:
    """Every evaluated row on ``--set`` as a markdown table (stdout and ``table-SET.md``) and a bar chart."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = ["| row | change | planned z bc / ours (m) | ours lower, 95 % CI | above terrain bc / ours (m) | "
             "ours lower, 95 % CI | length ours / bc | end to goal bc / ours (m) | collision-free bc / ours | "
             "depth AbsRel / δ<1.25 / error (m) |", "|" + " --- |" * 10]
    names, values = [], []
    for name, row in ROWS.items():
        path = args.root / name / f"eval-{args.set}" / "results.json"
        if not path.is_file():
            continue
        r = row_summary(json.loads(path.read_text()))
        names.append(name)
        values.append(r)
        lines.append(
            f"| {name} | {row.label} | {r['z_bc']:.2f} / {r['z_ours']:.2f} | {r['z_lower_pct']:.1f} % "
            f"[{r['z_lower_ci'][0]:.1f}, {r['z_lower_ci'][1]:.1f}] | {r['agl_bc']:.2f} / {r['agl_ours']:.2f} | "
            f"{r['agl_lower_pct']:.1f} % [{r['agl_lower_ci'][0]:.1f}, {r['agl_lower_ci'][1]:.1f}] | "
            f"{r['length_ratio']:.2f} | {r['end_bc']:.1f} / {r['end_ours']:.1f} | {r['free_bc']} / {r['free_ours']} "
            f"of {r['pairs']} | {r['abs_rel']:.3f} / {r['delta']:.3f} / {r['depth_m']:.1f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    (args.root / f"table-{args.set}.md").write_text(text)
    if not values:
        return
    fig, axes = plt.subplots(1, 3, figsize=(13, 0.5 * len(names) + 1.8), sharey=True)
    y = np.arange(len(names))[::-1]
    for ax, key, ci, title, target in ((axes[0], "z_lower_pct", "z_lower_ci", "planned z: ours lower than BC (%)", 20),
                                       (axes[1], "agl_lower_pct", "agl_lower_ci",
                                        "height above terrain: ours lower (%)", 30),
                                       (axes[2], "length_ratio", None, "length ours / BC", None)):
        v = np.array([r[key] for r in values])
        err = None if ci is None else np.abs(np.array([r[ci] for r in values]).T - v)
        ax.barh(y, v, xerr=err, color="#d62728", alpha=0.8, capsize=3)
        if target is not None:
            ax.axvline(target, color="k", ls="--", lw=1, label=f"target {target} %")
            ax.set_xlim(right=max(target * 1.15, ax.get_xlim()[1]))
            ax.legend(fontsize=8)
        else:
            ax.axvspan(0.9, 1.1, color="0.85", label="target 0.9-1.1", zorder=0)
            ax.legend(fontsize=8)
        ax.set_title(title, fontsize=9)
    axes[0].set_yticks(y, names)
    fig.suptitle(f"lite study, {values[0]['pairs']} pairs ({args.set}); bars: paired 95 % bootstrap intervals",
                 fontsize=10, y=1.04)
    fig.savefig(args.root / f"ablation-{args.set}.png", dpi=110, bbox_inches="tight")


def frontier(args: argparse.Namespace) -> None:
    """Ours' lead in planned z (with its 95 % interval) against its one-shot collision-free share, one
    point per evaluated directory under ``--root``: levers that trade height for safety lie on one
    curve, a lever that helps lies above or to the right of it (``frontier-SET.png``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    found = sorted((p.parent.parent.name, row_summary(json.loads(p.read_text())))
                   for p in args.root.glob(f"*/eval-{args.set}/results.json"))
    if not found:
        raise SystemExit(f"no {args.root}/*/eval-{args.set}/results.json to plot")
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, r in found:
        free = 100.0 * r["free_ours"] / r["pairs"]
        low, high = r["z_lower_ci"]
        ax.errorbar(free, r["z_lower_pct"], yerr=[[r["z_lower_pct"] - low], [high - r["z_lower_pct"]]], fmt="o",
                    color="#d62728", ecolor="0.6", capsize=3)
        ax.annotate(name, (free, r["z_lower_pct"]), textcoords="offset points", xytext=(5, 4), fontsize=7)
    ax.axhline(20, color="k", ls="--", lw=1)
    ax.axvline(95, color="k", ls="--", lw=1)
    ax.fill_between([95, 100], 20, max(25, ax.get_ylim()[1]), color="0.9", zorder=0, label="issue 18's target")
    ax.set_xlabel(f"ours one-shot collision-free (% of {found[0][1]['pairs']} pairs, {args.set})")
    ax.set_ylabel("planned z: ours lower than BC (%), 95 % CI")
    ax.set_xlim(right=100.5)
    ax.legend(fontsize=8, loc="lower left")
    fig.savefig(args.root / f"frontier-{args.set}.png", dpi=110, bbox_inches="tight")
    print(f"study: {len(found)} rows in {args.root / f'frontier-{args.set}.png'}", file=sys.stderr)


REPRODUCTIONS_STEEP = ("steep4_r3", "lite1_steep", "lite2_steep", "lite3_steep")
"""``noe reproduce --preset lite --run-seed N`` for N = 0, 1, 2, 3: the preset since 2026-12-21 (+ the steep
terrain, the clearance radius). Run seed 0 was trained by this study from the same stages (steep4's
BC and depth stage, then ours)."""
REPRODUCTIONS_1200 = ("traj1200_full", "lite1_1200", "lite2_1200")
"""``noe reproduce --preset lite --run-seed N`` for N = 0, 1, 2: the preset of 2026-12-20 (1,200 paths)."""


def reproductions(args: argparse.Namespace) -> None:
    """Per recipe and evaluation set, the mean and the range over its reproductions (markdown,
    stdout and ``reproductions.md``): what the lite recipe gives, run to run."""
    keys = (("planned z: ours lower than BC (%)", "z_lower_pct", 1), ("above terrain: ours lower (%)", "agl_lower_pct", 1),
            ("length ours / BC", "length_ratio", 2), ("end to goal, ours (m)", "end_ours", 1),
            ("end to goal, BC (m)", "end_bc", 1), ("collision-free ours", "free_ours", 1),
            ("collision-free BC", "free_bc", 1), ("depth AbsRel", "abs_rel", 3), ("depth δ<1.25", "delta", 3),
            ("depth error (m)", "depth_m", 1))
    lines = []
    for recipe, names in (("the lite preset: 1,200 paths + 600 on a steep terrain, clearance radius 3 m",
                           REPRODUCTIONS_STEEP), ("the recipe of 2026-12-20, 1,200 paths", REPRODUCTIONS_1200),
                          ("the recipe of 2026-12-18, 300 paths", REPRODUCTIONS)):
        lines.append(f"\n## {recipe}")
        for set_name, spec in EVAL_SETS.items():
            lines += _reproduction_table(args.root, names, set_name, spec, keys)
    text = "\n".join(lines).lstrip() + "\n"
    print(text)
    (args.root / "reproductions.md").write_text(text)


def _reproduction_table(root: Path, names: tuple[str, ...], set_name: str, spec: dict[str, Any],
                        keys: tuple[tuple[str, str, int], ...]) -> list[str]:
    found = [(name, row_summary(json.loads(p.read_text()))) for name in names
             if (p := root / name / f"eval-{set_name}" / "results.json").is_file()]
    if not found:
        return []
    lines = [f"\n{set_name} ({spec['pairs']} pairs, seed {spec['seed']}, terrain {spec['terrain'] or 'default'}), "
             f"{len(found)} reproductions:\n", "| metric | " + " | ".join(n for n, _ in found) + " | mean | range |",
             "|" + " --- |" * (len(found) + 3)]
    for label, key, digits in keys:
        v = np.array([r[key] for _, r in found], dtype=float)
        cells = " | ".join(f"{x:.{digits}f}" for x in v)
        lines.append(f"| {label} | {cells} | {v.mean():.{digits}f} | {v.min():.{digits}f} to {v.max():.{digits}f} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("command", choices=("train", "evaluate", "table", "reproductions", "frontier"))
    parser.add_argument("rows", nargs="*", help=f"rows: {', '.join(ROWS)}")
    parser.add_argument("--data", type=Path, default=Path("runs/data600"))
    parser.add_argument("--root", type=Path, default=Path("runs/study"))
    parser.add_argument("--set", default="table1", choices=sorted(EVAL_SETS))
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--method", dest="methods", action="append", choices=("bc", "ours"),
                        help="train only this method (repeatable; default both): one process per method, so "
                             "that ours trains beside bc once bc's depth stage is done")
    parser.add_argument("--workers", type=int, default=2, help="processes planning the expert's pairs on a cache miss")
    args = parser.parse_args()
    unknown = set(args.rows) - set(ROWS)
    if unknown:
        parser.error(f"unknown rows {', '.join(sorted(unknown))}: choose from {', '.join(ROWS)}")
    args.methods = args.methods or ["bc", "ours"]
    import torch

    torch.set_num_threads(args.threads)
    if args.command in ("table", "reproductions", "frontier"):
        {"table": table, "reproductions": reproductions, "frontier": frontier}[args.command](args)
        return
    for name in args.rows:
        (train_row if args.command == "train" else evaluate_row)(name, args)


if __name__ == "__main__":
    main()
