"""``noe collect``: expert paths on the training quarter, rendered into a training dataset.

    noe collect --terrain T.tif --out data/lite --workers 2 --preset lite --set data.trajectories=200
    noe collect --terrain T.tif --out data/paper --preset paper --seed 1 \
        --cluster tcp://HEAD:8786                # on a running Dask cluster (docs/scaling.md)
    noe collect --terrain T.tif --out data/v96 --set camera.width=96 --set camera.height=96
    noe collect --inspect data/lite              # counts (JSON on stdout) and data/lite/contact_sheet.png

Running the same command again resumes: complete trajectories are kept, the missing ones are
collected (see ``models.data.collect``); a larger ``data.trajectories`` grows the dataset. With
``--workers`` > 1 a local Dask cluster of that many processes collects; with ``--cluster`` a running
one does, and the files are written here either way. ``--set`` and ``--config`` change the preset's
camera, expert and data sections (``models.config_overrides``): the expert's budget
(``data.expert_time_s``, ``data.expert_iterations``), the sample spacing (``data.sample_step_m``),
the image size (``camera.width``, ``camera.height``; the policy trained on the data takes its camera
from it).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..config import PRESET_NAMES
from ..config_overrides import add_config_arguments

SECTIONS = ("camera", "expert", "data")
"""What a collection depends on (``models.data.storage.COLLECTION_SECTIONS``); the network and its
training are ``noe train``'s."""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("collect", help="collect expert paths and camera images into a dataset",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--terrain", type=Path, help="terrain file (.tif, .npy, .npz)")
    parser.add_argument("--out", type=Path, help="dataset directory to create or resume")
    parser.add_argument("--workers", type=int, default=1,
                        help="local worker processes, each planning and rendering (default 1: this process)")
    add_cluster_argument(parser)
    parser.add_argument("--preset", choices=PRESET_NAMES, default="lite", help="configuration preset (default lite)")
    add_config_arguments(parser, SECTIONS)
    parser.add_argument("--seed", type=int, default=0, help="seed of the start/goal pairs and the expert (default 0)")
    parser.add_argument("--inspect", type=Path, metavar="DATASET", help="print counts and write a contact sheet instead")
    parser.add_argument("--sheet", type=Path, default=None, help="contact sheet path (default DATASET/contact_sheet.png)")
    parser.set_defaults(func=run_collect)


def add_cluster_argument(parser: argparse.ArgumentParser) -> None:
    """``--cluster ADDRESS``, shared by the commands whose work runs on a Dask cluster."""
    parser.add_argument("--cluster", default=None, metavar="ADDRESS",
                        help="a running Dask scheduler, e.g. tcp://HEAD:8786 (default: local processes; "
                             "--workers is then the cluster's business)")


def run_collect(args: argparse.Namespace) -> int:
    from terrains.errors import NoeError

    if args.inspect is not None:
        return run_inspect(args.inspect, args.sheet)
    if args.terrain is None or args.out is None:
        raise NoeError("collect needs --terrain and --out (or --inspect DATASET)")
    from tqdm import tqdm

    from models.config import check_policy_camera, preset
    from models.config_overrides import overrides, updated
    from models.data.collect import collect
    from terrains.io import load_terrain

    config = updated(preset(args.preset), overrides(args, SECTIONS, "collect"))
    check_policy_camera(config.camera)
    wanted = config.data.trajectories
    if args.workers < 1:
        raise NoeError(f"--workers must be at least 1, got {args.workers}")
    emap = load_terrain(args.terrain)
    where = f"the Dask cluster at {args.cluster}" if args.cluster else f"{args.workers} workers"
    print(f"noe collect: {wanted} trajectories on {args.terrain} ({args.preset}, {where}) into {args.out}",
          file=sys.stderr)
    bar = tqdm(total=wanted, unit="traj", file=sys.stderr, dynamic_ncols=True)
    samples = 0

    def progress(result) -> None:
        nonlocal samples
        samples += result.n_samples
        bar.update(int(result.feasible))
        rate = samples / max(bar.format_dict["elapsed"], 1e-9)
        bar.set_postfix_str(f"{samples} samples, {rate:.1f} samples/s")

    try:
        summary = collect(emap, config, args.out, trajectories=wanted, workers=args.workers, cluster=args.cluster,
                          seed=args.seed, progress=progress)
    finally:
        bar.close()
    print(f"noe collect: {summary.feasible} trajectories in {args.out} ({summary.resumed} kept from before, "
          f"{summary.samples_written} samples written, {summary.skipped} pairs infeasible) in "
          f"{summary.seconds:.0f} s", file=sys.stderr)
    if summary.feasible < wanted:
        raise NoeError(f"only {summary.feasible} of {wanted} pairs were feasible: raise the expert's budget "
                       "(--set data.expert_time_s=S or data.expert_iterations=N)")
    return 0


def run_inspect(root: Path, sheet: Path | None) -> int:
    from models.data.contact_sheet import contact_sheet, dataset_counts
    from models.data.storage import DatasetReader
    from terrains.errors import NoeError

    dataset = DatasetReader(root)
    counts = dataset_counts(dataset)
    print(json.dumps(counts, indent=1))
    if len(dataset) == 0:
        raise NoeError(f"{root} holds no samples yet")
    out = contact_sheet(dataset, sheet or root / "contact_sheet.png")
    print(f"noe collect: {counts['trajectories']} trajectories, {counts['samples']} samples; wrote {out}",
          file=sys.stderr)
    return 0
