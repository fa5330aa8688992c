"""``noe train``, ``noe export-onnx`` and ``noe ship-checkpoint``: train a student policy, export it for
onnxruntime, copy it without its training state for shipping.

    noe train --data DATASET --method ours --out ours.pt [--preset lite|paper] [--resume]
    noe train --data DATASET --method bc --out bc.pt --set train.epochs=40 --set train.dz_des_m=3
    noe export-onnx                                  # re-export every shipped bc.pt and ours.pt beside them
    noe export-onnx --checkpoint ours.pt [--out ours.onnx]
    noe train --data DATASET --method ours --out ours.pt --depth-from bc.pt   # share bc's depth stage
    noe ship-checkpoint --checkpoint runs/lite/ours.pt --out models/checkpoints/ours.pt   # no Adam state

``train`` writes the checkpoint after every epoch, and beside it ``ours.losses.csv`` and
``ours.losses.png``; ``--resume`` continues the checkpoint at ``--out``. The preset defaults to
the dataset's; ``--set`` and ``--config`` change its policy and train sections
(``models.config_overrides``; the camera, expert and data sections are the dataset's).
``export-onnx`` writes ``X.onnx`` beside ``X.pt`` unless ``--out`` says otherwise; after retraining
the shipped checkpoints, run it with no arguments so that a torch-free server serves the new ones
(``models.policy.onnx_cache``). On a machine shared with other jobs, ``--threads 1`` avoids OpenMP
threads waiting on each other (measured at load 4 on 2 cores: 102 samples/s with one thread, 6
with two). Multi-GPU: ``torchrun --standalone --nproc_per_node=N -m noe train ...`` (see
``models.policy.training``).
"""

from __future__ import annotations

import argparse
import sys

from ..config import METHODS, PRESET_NAMES
from ..config_overrides import add_config_arguments

SECTIONS = ("policy", "train")
"""What a training run may change; the rest of its configuration is the dataset's."""


def register(subparsers: argparse._SubParsersAction) -> None:
    train = subparsers.add_parser("train", help="train a student policy (ours or bc) on a dataset",
                                  description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    train.add_argument("--data", required=True, nargs="+", metavar="DATASET",
                       help="dataset directory written by `noe collect`; several (each of its own terrain) "
                            "train as one")
    train.add_argument("--method", required=True, choices=METHODS, help="training objective")
    train.add_argument("--out", required=True, help="checkpoint file to write (.pt)")
    train.add_argument("--preset", choices=PRESET_NAMES, default=None,
                       help="network and optimiser preset (default: the dataset's)")
    add_config_arguments(train, SECTIONS)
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
                        help="checkpoint written by `noe train` (repeatable; default: the shipped bc.pt and ours.pt, "
                             "and those of each models/checkpoints/<vehicle>/)")
    export.add_argument("--out", help="ONNX file to write (one checkpoint only; default: beside it, X.onnx)")
    export.set_defaults(func=run_export)


def run_train(args: argparse.Namespace) -> int:
    import os
    from pathlib import Path

    from models.config_overrides import overrides, updated
    from models.data.dataset import training_dataset
    from models.policy.training import fit, loss_files, training_config
    from terrains.errors import NoeError

    table = overrides(args, SECTIONS, "train")
    if args.threads is not None and args.threads < 1:
        raise NoeError(f"--threads must be at least 1, got {args.threads}")
    if args.resume and not Path(args.out).is_file():
        raise NoeError(f"--resume given but there is no checkpoint at {args.out}")
    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)
    dataset = training_dataset(args.data)
    config = updated(training_config(dataset.config, args.preset), table)
    main_process = os.environ.get("RANK", "0") == "0"  # under torchrun only rank 0 reports
    if main_process:
        print(f"noe train: {args.method} on {len(dataset)} samples from {' '.join(args.data)}, preset {config.preset}, "
              f"{config.train.depth_epochs} depth and {config.train.epochs} joint epochs in {config.train.precision}",
              file=sys.stderr)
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

    shipped = [folder / f"{name}.pt" for folder in (SHIPPED_CHECKPOINTS, *sorted(SHIPPED_CHECKPOINTS.iterdir()))
               for name in ("bc", "ours") if (folder / f"{name}.pt").is_file()]
    checkpoints = [Path(c) for c in args.checkpoint] if args.checkpoint else shipped
    if args.out and len(checkpoints) > 1:
        raise NoeError("--out names one file: give one --checkpoint with it")
    for checkpoint in checkpoints:
        out = export_onnx(checkpoint, args.out or checkpoint.with_suffix(".onnx"))
        print(f"noe export-onnx: wrote {out}", file=sys.stderr)
    return 0
