"""``noe train``, ``noe export-onnx`` and ``noe ship-checkpoint``: train a student policy, export it for
onnxruntime, copy it without its training state for shipping.

    noe train --data DATASET --method ours --out ours.pt [--preset lite|paper] [--epochs E] [--resume]
    noe train --data DATASET --method bc --out bc.pt
    noe export-onnx                                  # re-export the shipped bc.pt and ours.pt beside them
    noe export-onnx --checkpoint ours.pt [--out ours.onnx]
    noe train --data DATASET --method ours --out ours.pt --depth-from bc.pt   # share bc's depth stage
    noe ship-checkpoint --checkpoint runs/lite/ours.pt --out models/checkpoints/ours.pt   # no Adam state

``train`` writes the checkpoint after every epoch, and beside it ``ours.losses.csv`` and
``ours.losses.png``; ``--resume`` continues the checkpoint at ``--out``. The preset defaults to
the dataset's. ``export-onnx`` writes ``X.onnx`` beside ``X.pt`` unless ``--out`` says otherwise;
after retraining the shipped checkpoints, run it with no arguments so that a torch-free server
serves the new ones (``models.policy.onnx_cache``). On a machine shared with other jobs, ``--threads 1`` avoids OpenMP threads
waiting on each other (measured at load 4 on 2 cores: 102 samples/s with one thread, 6 with two). Multi-GPU: ``torchrun --standalone --nproc_per_node=N -m noe train ...``
(see ``models.policy.training``).
"""

from __future__ import annotations

import argparse
import sys

from ..config import PRECISIONS


def register(subparsers: argparse._SubParsersAction) -> None:
    train = subparsers.add_parser("train", help="train a student policy (ours or bc) on a dataset",
                                  description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    train.add_argument("--data", required=True, nargs="+", metavar="DATASET",
                       help="dataset directory written by `noe collect`; several (each of its own terrain) "
                            "train as one")
    train.add_argument("--method", required=True, choices=("ours", "bc"), help="training objective")
    train.add_argument("--out", required=True, help="checkpoint file to write (.pt)")
    train.add_argument("--preset", choices=("lite", "paper"), default=None,
                       help="network and optimiser preset (default: the dataset's)")
    train.add_argument("--epochs", type=int, default=None, help="joint training epochs (default: the preset's)")
    train.add_argument("--depth-epochs", type=int, default=None,
                       help="epochs of the depth stage before them, 0 for none (default: the preset's)")
    train.add_argument("--precision", choices=PRECISIONS, default=None,
                       help="arithmetic of the convolutions (default: the preset's); bfloat16 is faster on CPUs "
                            "with AMX or AVX512-BF16 and on GPUs, slower elsewhere")
    train.add_argument("--depth-widths", type=int, nargs=4, default=None, metavar="W",
                       help="stage widths of the depth branch's encoder (default: the preset's widths); wider "
                            "costs in the depth stage only")
    train.add_argument("--depth-view-share", type=float, default=None, metavar="P",
                       help="on data with depth views: the share of the joint stage's samples the planner sees "
                            "from their depth view, so it learns its height from the images (default: the "
                            "preset's, 0)")
    train.add_argument("--resume", action="store_true", help="continue training the checkpoint at --out")
    train.add_argument("--depth-from", default=None, metavar="CKPT",
                       help="take the depth stage (TrainConfig.depth_epochs) from this checkpoint of the same "
                            "data, e.g. the other method's, instead of training it again")
    train.add_argument("--threads", type=int, default=None,
                       help="torch intra-op threads (default torch's; on a machine shared with other jobs "
                            "1 is often many times faster)")
    train.add_argument("--quiet", action="store_true", help="no progress bar")
    train.set_defaults(func=run_train)

    ship = subparsers.add_parser("ship-checkpoint", help="copy a checkpoint without the optimizer's state",
                                 description="Write a copy of a checkpoint without Adam's state and the "
                                             "scheduler (what --resume needs and a user does not): about a "
                                             "third of the size.")
    ship.add_argument("--checkpoint", required=True, help="checkpoint written by `noe train`")
    ship.add_argument("--out", required=True, help="checkpoint file to write")
    ship.set_defaults(func=run_ship)

    export = subparsers.add_parser("export-onnx", help="export a trained policy to ONNX")
    export.add_argument("--checkpoint", action="append",
                        help="checkpoint written by `noe train` (repeatable; default: the shipped bc.pt and ours.pt)")
    export.add_argument("--out", help="ONNX file to write (one checkpoint only; default: beside it, X.onnx)")
    export.set_defaults(func=run_export)


def run_train(args: argparse.Namespace) -> int:
    import os
    from dataclasses import replace
    from pathlib import Path

    from models.data.dataset import training_dataset
    from models.policy.training import fit, loss_files, training_config
    from terrains.errors import NoeError

    if args.epochs is not None and args.epochs < 1:
        raise NoeError(f"--epochs must be at least 1, got {args.epochs}")
    if args.depth_epochs is not None and args.depth_epochs < 0:
        raise NoeError(f"--depth-epochs must be at least 0, got {args.depth_epochs}")
    if args.threads is not None and args.threads < 1:
        raise NoeError(f"--threads must be at least 1, got {args.threads}")
    if args.resume and not Path(args.out).is_file():
        raise NoeError(f"--resume given but there is no checkpoint at {args.out}")
    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)
    dataset = training_dataset(args.data)
    config = training_config(dataset.config, args.preset, args.epochs, args.depth_epochs, args.precision,
                             None if args.depth_widths is None else tuple(args.depth_widths))
    if args.depth_view_share is not None:
        config = replace(config, train=replace(config.train, depth_view_share=args.depth_view_share))
    main_process = os.environ.get("RANK", "0") == "0"  # under torchrun only rank 0 reports
    if main_process:
        views, share = "", config.train.depth_view_share
        if config.data.depth_view_heights_m is not None:
            planner = f"the planner on them for {100 * share:.0f} % of its samples" if share else ""
            if config.train.depth_epochs:
                views = ", the depth stage on the data's depth views" + (f", {planner}" if share else "")
            else:
                views = f", {planner} (no depth stage)" if share else \
                    "; the data's depth views go unused without a depth stage"
        print(f"noe train: {args.method} on {len(dataset)} samples from {' '.join(args.data)}, preset {config.preset}, "
              f"{config.train.depth_epochs} depth and {config.train.epochs} joint epochs in {config.train.precision}"
              f"{views}", file=sys.stderr)
    ckpt = fit(dataset, config, method=args.method, out=args.out, resume=args.resume, progress=not args.quiet,
               depth_from=args.depth_from)
    if not main_process:
        return 0
    last = ckpt["history"][-1] if ckpt["history"] else {}
    csv_path, png_path = loss_files(args.out)
    print(f"noe train: wrote {args.out} (epoch {ckpt['epoch']}, val loss {last.get('val_total', float('nan')):.4g}), "
          f"{csv_path}, {png_path}", file=sys.stderr)
    return 0


def run_ship(args: argparse.Namespace) -> int:
    from pathlib import Path

    from models.policy.checkpoint import ship_checkpoint

    out = ship_checkpoint(args.checkpoint, args.out)
    print(f"noe ship-checkpoint: wrote {out} ({Path(out).stat().st_size / 1e6:.1f} MB, "
          f"from {Path(args.checkpoint).stat().st_size / 1e6:.1f} MB)", file=sys.stderr)
    return 0


def run_export(args: argparse.Namespace) -> int:
    from pathlib import Path

    from models.policy.onnx_cache import SHIPPED_CHECKPOINTS
    from models.policy.onnx_export import export_onnx
    from terrains.errors import NoeError

    checkpoints = [Path(c) for c in args.checkpoint or (SHIPPED_CHECKPOINTS / "bc.pt", SHIPPED_CHECKPOINTS / "ours.pt")]
    if args.out and len(checkpoints) > 1:
        raise NoeError("--out names one file: give one --checkpoint with it")
    for checkpoint in checkpoints:
        out = export_onnx(checkpoint, args.out or checkpoint.with_suffix(".onnx"))
        print(f"noe export-onnx: wrote {out}", file=sys.stderr)
    return 0
