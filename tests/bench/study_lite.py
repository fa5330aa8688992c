"""The lite training study: which lever makes ``ours`` fly lower than BC, measured alike.

    .venv/bin/python tests/bench/study_lite.py train ROW [ROW ...] [--method bc|ours]   # train a row's policies
    .venv/bin/python tests/bench/study_lite.py evaluate ROW [--set table1|seeds100|terrain7|dem|coast|dem_relief30]
    .venv/bin/python tests/bench/study_lite.py table                  # the ablation table (markdown) and figure
    .venv/bin/python tests/bench/study_lite.py reproductions          # the lite reproductions per recipe: mean, range
    .venv/bin/python tests/bench/study_lite.py frontier --set seeds300 # every evaluated row: height lead against safety

The rows are data, ``tests/bench/recipes/*.toml`` (the format: ``recipes/levers.toml``'s header).
Every row trains on one deterministic dataset (``noe collect ... --set data.expert_iterations=2000
--set data.sample_step_m=2.5``, collected once: ``--data``), seen through a view that keeps its first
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
from models.config_overrides import merged, read_table, updated  # noqa: E402
from models.policy import network  # noqa: E402,F401  torchvision before any GL context

RECIPES = Path(__file__).resolve().with_name("recipes")
"""The study's rows as data: ``base.toml`` under every row, then one file per chapter of the study."""
RECIPE_FILES = ("levers", "expectile", "paths", "terrains", "flyable")
"""In the order the tables list the rows."""


@dataclass(frozen=True)
class Row:
    """One variant of the study (a table of ``recipes/*.toml``)."""

    label: str
    """What changes against its parent, as the table shows it."""
    trajectories: int = 200
    """Expert paths of the dataset used (its first ones)."""
    thin: int = 2
    """Keep every thin-th sample of a path (the dataset has one every 2.5 m: 2 = every 5 m)."""
    tables: dict[str, Any] = field(default_factory=dict)
    """Its ``train`` and ``policy`` tables, put over ``base.toml`` (``models.config_overrides``)."""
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
    trained_at: str | None = None
    """The last commit that can train the row, when its lever has left noe since (evaluating and
    tabulating its checkpoints still work here)."""


def load_rows() -> dict[str, Row]:
    """Every row of the recipe files, in their order."""
    rows: dict[str, Row] = {}
    for name in RECIPE_FILES:
        for row, raw in read_table(RECIPES / f"{name}.toml").items():
            tables = {section: raw.pop(section) for section in ("train", "policy") if section in raw}
            data = raw.pop("data", None)
            rows[row] = Row(**raw, tables=tables, data=tuple(data) if isinstance(data, list) else data)
    return rows


ROWS = load_rows()
REPRODUCTIONS = ("lite0", "lite1", "lite2")
"""``noe reproduce --preset lite --set data.trajectories=300 --run-seed N --out runs/repro/seedN`` for
N = 0, 1, 2: the recipe of 2026-12-18 (300 paths; the preset has 1,200 since 2026-12-20), three
independent runs (collection and training seeded by N)."""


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
    """The dataset's camera, expert and data; the lite network and the default training, with
    ``base.toml`` and the row's tables put in."""
    start = replace(view.config, preset="lite", policy=preset("lite").policy, train=TrainConfig())
    return updated(start, merged([read_table(RECIPES / "base.toml"), row.tables]))


def bc_checkpoint(name: str, args: argparse.Namespace) -> Path:
    """Row ``name``'s BC: its ready checkpoints' or the one it trained."""
    ready = ROWS[name].checkpoints
    return Path(ready) / "bc.pt" if ready else args.root / name / "bc.pt"


def train_row(name: str, args: argparse.Namespace) -> None:
    from models.data.dataset import training_dataset
    from models.evaluation.reproduce import stage_train_both
    from models.policy.training import fit

    row = ROWS[name]
    if row.trained_at:
        raise SystemExit(f"row {name} uses a lever noe no longer has: train it at commit {row.trained_at}")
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
