"""Training speed in float32 against bfloat16 (``TrainConfig.precision``), per stage and image size.

    .venv/bin/python tests/bench/bench_precision.py [--sizes 64 96 128] [--steps 8] [--threads N]

Times :func:`models.policy.training.train_step` of the lite network on batches of the preset's size
(synthetic images over the embedded default terrain, as ``bench_policy.py``): the *depth stage* (the
depth branch alone, L_depth) and the *joint* step as ``fit`` runs it (the frozen branch's depth given,
the full "ours" objective with the clearance radius). Both precisions start from the same weights; the
ratio of their medians is measured in the same run. The first step's total loss of each shows what
bfloat16 changes in the numbers. Prints a markdown table. Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from dataclasses import replace
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from bench_policy import synthetic_batch, time_calls  # noqa: E402

from models.config import PRECISIONS, NoeConfig, preset  # noqa: E402
from models.policy.losses import LossTerrain  # noqa: E402
from models.policy.network import build_policy  # noqa: E402
from models.policy.training import make_optimizer, train_step  # noqa: E402
from terrains import default_terrain  # noqa: E402


def step_seconds(config: NoeConfig, batch: dict[str, torch.Tensor], terrain: LossTerrain, depth_stage: bool,
                 steps: int) -> tuple[float, float]:
    """(median seconds of a training step, total loss of the first) for ``config``'s precision."""
    torch.manual_seed(0)
    model = build_policy(config)
    optimizer, scheduler = make_optimizer(model, config.train, (10 * steps, 10 * steps))
    first = train_step(model, batch, optimizer, scheduler, terrain, "ours", config.train,
                       depth_stage=depth_stage, depth_frozen=not depth_stage)["total"]
    times = time_calls(lambda: train_step(model, batch, optimizer, scheduler, terrain, "ours", config.train,
                                          depth_stage=depth_stage, depth_frozen=not depth_stage), steps, 2)
    return statistics.median(times), first


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 96, 128], help="image sizes (square)")
    parser.add_argument("--steps", type=int, default=8, help="training steps timed per cell")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default torch's)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    emap = default_terrain()
    lite = preset("lite")
    terrain = LossTerrain.of(emap, torch.device("cpu"), lite.train.clearance_radius_m)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, batch {lite.train.batch_size}\n")
    print("| image | stage | float32 samples/s | bfloat16 samples/s | speed-up | first loss float32 / bfloat16 |")
    print("| --- | --- | ---: | ---: | ---: | --- |")
    for size in args.sizes:
        config = replace(lite, camera=replace(lite.camera, width=size, height=size))
        full = synthetic_batch(config, emap, config.train.batch_size)
        n = config.train.batch_size
        for stage, depth_stage in (("depth stage", True), ("joint", False)):
            batch = full if depth_stage else {**full, "pred_log_depth": full["log_depth"]}
            cells = {p: step_seconds(replace(config, train=replace(config.train, precision=p)), batch, terrain,
                                     depth_stage, args.steps) for p in PRECISIONS}
            (t32, l32), (t16, l16) = cells["float32"], cells["bfloat16"]
            print(f"| {size}x{size} | {stage} | {n / t32:.0f} | {n / t16:.0f} | {t32 / t16:.2f} | {l32:.5g} / {l16:.5g} |",
                  flush=True)


if __name__ == "__main__":
    main()
