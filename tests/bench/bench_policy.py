"""Benchmark of the student policy: training samples/s and inference ms per plan, torch and ONNX.

    .venv/bin/python tests/bench/bench_policy.py [--calls 100] [--paper] [--threads N]

Training: ``train_step`` (forward, the full objective with its terrain lookups and collision
labels, backward, Adam) on batches of the preset's size, synthetic images at the preset's
resolution over the embedded default terrain; the baseline, measured in the same run, is one
torchvision ResNet18 forward + backward on the forward images alone (the usual reference network).
Inference: :meth:`PolicyPlanner.plan` (preprocessing, network, mode choice, world frame) per call,
mean and std over ``--calls`` calls after warm-up, from a checkpoint (torch) and from its ONNX
export (onnxruntime); ``--paper`` adds the paper preset (ResNet50 at 224x224) with fewer calls.
Prints a markdown table.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import torchvision

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from models.config import NoeConfig, preset  # noqa: E402
from models.policy.checkpoint import save_checkpoint  # noqa: E402
from models.policy.inference import PolicyPlanner  # noqa: E402
from models.policy.losses import LossTerrain  # noqa: E402
from models.policy.network import build_policy, parameter_count  # noqa: E402
from models.policy.onnx_export import export_onnx  # noqa: E402
from models.policy.training import make_optimizer, train_step  # noqa: E402
from terrains import CameraImages, default_terrain, terrain_id  # noqa: E402
from terrains.camera import quaternion_from_euler  # noqa: E402


def synthetic_batch(config: NoeConfig, emap, n: int) -> dict[str, torch.Tensor]:
    H, W, N = config.camera.height, config.camera.width, config.data.n_waypoints
    g = torch.Generator().manual_seed(0)
    sx, sy = emap.size_m
    xy = torch.rand(n, 2, generator=g) * torch.tensor([sx / 2, sy / 2]) + 50
    z = torch.tensor(np.asarray(emap.elevation(xy[:, 0].numpy(), xy[:, 1].numpy())), dtype=torch.float32) + 10
    steps = torch.arange(1, N + 1, dtype=torch.float32)[:, None] * torch.tensor([10.0, 0.0, 0.0])
    return {"rgb_forward": torch.rand(n, 3, H, W, generator=g), "rgb_tilted": torch.rand(n, 3, H, W, generator=g),
            "log_depth": torch.rand(n, 1, H, W, generator=g) * 0.5, "attitude": torch.zeros(n, 2),
            "heading": torch.rand(n, 3, generator=g), "label": steps.expand(n, N, 3).clone(),
            "position": torch.cat([xy, z[:, None]], dim=1), "yaw": torch.rand(n, generator=g) * 6.28}


def time_calls(fn, calls: int, warmup: int = 3) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(calls):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


def bench_training(config: NoeConfig, emap, steps: int, batch_size: int, workdir: Path
                   ) -> tuple[float, float, Path]:
    """(policy samples/s, baseline ResNet18 samples/s) as medians over ``steps`` batches, and the
    checkpoint of the trained policy (with Adam's state, as ``noe train`` writes it)."""
    batch = synthetic_batch(config, emap, batch_size)
    model = build_policy(config)
    optimizer, scheduler = make_optimizer(model, config.train, (0, 10 * steps))
    terrain = LossTerrain.of(emap)
    policy = time_calls(lambda: train_step(model, batch, optimizer, scheduler, terrain, "ours", config.train), steps, 2)
    resnet = torchvision.models.resnet18(weights=None, num_classes=8)
    base_opt = torch.optim.Adam(resnet.parameters())

    def baseline_step() -> None:
        base_opt.zero_grad()
        resnet(batch["rgb_forward"]).square().mean().backward()
        base_opt.step()

    base = time_calls(baseline_step, steps, 2)
    ckpt = save_checkpoint(workdir / f"{config.preset}.pt", {
        "config": config, "method": "ours", "terrain_id": terrain_id(emap), "dataset_id": "bench",
        "model": model.state_dict(), "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
        "epoch": 1, "history": []})
    return batch_size / statistics.median(policy), batch_size / statistics.median(base), ckpt


def bench_inference(config: NoeConfig, ckpt: Path, calls: int, threads: int | None) -> dict[str, list[float]]:
    """Per-call seconds of ``PolicyPlanner.plan`` from the checkpoint (torch) and its ONNX export."""
    onnx_path = export_onnx(ckpt, ckpt.with_suffix(".onnx"))
    rng = np.random.default_rng(0)
    H, W = config.camera.height, config.camera.width
    images = CameraImages(rng.integers(0, 256, (H, W, 3), dtype=np.uint8),
                          rng.integers(0, 256, (H, W, 3), dtype=np.uint8), np.ones((H, W), np.float32))
    pose = (np.array([300.0, 300.0, 40.0]), quaternion_from_euler(0.0, 0.0, 0.4), np.array([80.0, 10.0, -3.0]))
    times = {}
    for name, path in (("torch", ckpt), ("onnx", onnx_path)):
        planner = PolicyPlanner.load(path, threads=threads)
        times[name] = time_calls(lambda planner=planner: planner.plan(images, *pose), calls)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calls", type=int, default=100, help="inference calls per backend")
    parser.add_argument("--steps", type=int, default=8, help="training batches timed")
    parser.add_argument("--paper", action="store_true", help="also the paper preset (slow on a CPU)")
    parser.add_argument("--threads", type=int, default=None,
                        help="intra-op threads for training and both runtimes (default: each library's own)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    emap = default_terrain()
    rows = []
    # paper: batches of 4 for the timing (a batch of 32 at 224x224 needs > 10 GB on the CPU)
    presets = [("lite", args.calls, args.steps, 32)] + ([("paper", max(args.calls // 10, 5), 2, 4)] if args.paper else [])
    with tempfile.TemporaryDirectory() as tmp:
        for name, calls, steps, batch_size in presets:
            config = preset(name)
            train_sps, base_sps, ckpt = bench_training(config, emap, steps, batch_size, Path(tmp))
            inf = bench_inference(config, ckpt, calls, args.threads)
            size = (parameter_count(build_policy(config)) / 1e6, ckpt.stat().st_size / 1e6)
            rows.append((name, config, batch_size, train_sps, base_sps, inf, calls, size))
    print(f"torch {torch.__version__}, threads: {args.threads or 'library defaults'}\n")
    print("| preset | image | params (M) | checkpoint (MB) | batch | train samples/s | ResNet18 baseline samples/s | ratio "
          "| torch ms/plan (mean ± std) | ONNX ms/plan (mean ± std) | ONNX speed-up (medians) | calls |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for name, config, batch_size, train_sps, base_sps, inf, calls, (params_m, ckpt_mb) in rows:
        t, o = (np.array(inf[k]) * 1e3 for k in ("torch", "onnx"))
        print(f"| {name} | {config.camera.width}x{config.camera.height} | {params_m:.2f} "
              f"| {ckpt_mb:.1f} | {batch_size} | {train_sps:.1f} | {base_sps:.1f} | {train_sps / base_sps:.2f} "
              f"| {t.mean():.2f} ± {t.std():.2f} | {o.mean():.2f} ± {o.std():.2f} "
              f"| {np.median(t) / np.median(o):.2f} | {calls} |")


if __name__ == "__main__":
    main()
