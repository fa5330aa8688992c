"""Training the student policy (paper Section 4.4): small functions driven by one loop, :func:`fit`.

One CPU or GPU::

    noe train --data DATASET --method ours --out ours.pt               # lite preset
    noe train --data DATASET --method bc --out bc.pt --epochs 40
    noe train --data DATASET --method ours --out ours.pt --resume       # continue ours.pt

Several GPUs on one machine, through torch's DistributedDataParallel (one process per GPU)::

    torchrun --standalone --nproc_per_node=4 -m noe train --data DATASET --method ours \\
        --out ours.pt --preset paper

Distributed mode starts only when ``WORLD_SIZE`` > 1 (torchrun sets it); each rank trains on its
shard of the 80 % split, rank 0 validates on the whole 20 % and writes the checkpoint, the CSV
and the plot. The batch size is per process.

Adam with weight decay, the learning rate decayed linearly to zero over all steps, an 80/20
split of whole trajectories drawn with ``TrainConfig.seed``; batches are shuffled with ``seed + epoch``, so a run is
deterministic on the CPU and a resumed run continues exactly where it stopped. After every
epoch the checkpoint is rewritten (atomically), and the per-epoch losses go to ``CKPT.csv``
(next to it: ``ours.pt`` -> ``ours.losses.csv``) and a loss-curve PNG (``ours.losses.png``).
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Iterable
from dataclasses import replace
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset, Subset
from torch.utils.data.distributed import DistributedSampler

from terrains.atomic import atomic_path
from terrains.errors import NoeError

from ..config import METHODS, Method, NoeConfig, TrainConfig, preset
from .checkpoint import load_checkpoint, save_checkpoint
from .losses import LOSS_TERMS, LossTerrain, depth_objective, objective
from .network import build_policy


def split_indices(groups: np.ndarray, val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """A seeded split of the samples into (train, validation) *by trajectory*: ``groups`` (n,)
    names each sample's trajectory, and whole trajectories go to one side, because neighbouring
    samples of one path look alike and would leak into the validation loss."""
    groups = np.asarray(groups)
    names = np.unique(groups)
    if len(names) < 2:
        raise NoeError(f"the data holds {len(names)} trajectory; training needs at least 2 to split off validation")
    order = torch.randperm(len(names), generator=torch.Generator().manual_seed(seed)).numpy()
    n_val = min(max(1, round(len(names) * val_fraction)), len(names) - 1)
    is_val = np.isin(groups, names[order[:n_val]])
    return np.flatnonzero(~is_val).tolist(), np.flatnonzero(is_val).tolist()


def lr_factor(step: int, stage_steps: tuple[int, int]) -> float:
    """Learning-rate multiplier at optimizer step ``step``: decayed linearly to zero over the depth
    stage's steps, then again from 1 over the joint training's (``stage_steps`` = (depth, joint))."""
    depth, joint = stage_steps
    t = step / max(depth, 1) if step < depth else (step - depth) / max(joint, 1)
    return 1.0 - min(max(t, 0.0), 1.0)


def make_optimizer(model: nn.Module, config: TrainConfig, stage_steps: tuple[int, int]
                   ) -> tuple[torch.optim.Optimizer, torch.optim.lr_scheduler.LambdaLR]:
    """Adam with weight decay, and the learning rate decayed to zero over each stage (:func:`lr_factor`)."""
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: lr_factor(step, stage_steps))
    return optimizer, scheduler


def _to(batch: dict[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def autocast(config: TrainConfig, device: torch.device) -> torch.autocast:
    """The precision of the network's forward in training (``TrainConfig.precision``)."""
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=config.precision == "bfloat16")


def _forward(model: nn.Module, batch: dict[str, torch.Tensor], config: TrainConfig):
    with autocast(config, batch["rgb_forward"].device):
        return model(batch["rgb_forward"], batch["rgb_tilted"], batch["attitude"], batch["heading"],
                     log_depth=batch.get("pred_log_depth"))


class WithDepth(Dataset):
    """The items of ``dataset`` with a frozen depth branch's prediction attached as ``pred_log_depth``."""

    def __init__(self, dataset: Dataset, predicted: torch.Tensor) -> None:
        self.dataset, self.predicted = dataset, predicted

    def __len__(self) -> int:
        return len(self.predicted)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return {**self.dataset[i], "pred_log_depth": self.predicted[i]}


@torch.no_grad()
def predict_depth(model: nn.Module, dataset: Dataset, config: TrainConfig, device: torch.device) -> torch.Tensor:
    """(N, 1, H, W) the depth branch's prediction for every sample, in eval mode.

    A frozen branch gives every sample the same depth in every epoch, so the joint training
    computes it once: an epoch then runs the planning branch alone (about a third of the
    network's work).
    """
    depth = _depth_branch(model)
    depth.eval()
    out = []
    for batch in DataLoader(dataset, batch_size=2 * config.batch_size):
        with autocast(config, device):
            out.append(depth(batch["rgb_forward"].to(device), batch["rgb_tilted"].to(device)).cpu())
    return torch.cat(out)


def set_depth_frozen(model: nn.Module, frozen: bool) -> None:
    """Freeze (or thaw) the depth branch: no gradients, and its batch-norm statistics fixed."""
    depth = _depth_branch(model)
    for p in depth.parameters():
        p.requires_grad_(not frozen)
    if frozen:
        depth.eval()


def _average_gradients(module: nn.Module) -> None:
    import torch.distributed as dist

    for p in module.parameters():
        if p.grad is not None:
            dist.all_reduce(p.grad)
            p.grad /= dist.get_world_size()


def _unwrap(model: nn.Module) -> nn.Module:
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model


def _depth_branch(model: nn.Module) -> nn.Module:
    return cast(nn.Module, _unwrap(model).depth)


def _terms(model: nn.Module, batch: dict[str, torch.Tensor], terrain: LossTerrain, method: Method,
           config: TrainConfig, depth_stage: bool) -> dict[str, torch.Tensor]:
    """The loss terms of one batch: the depth stage runs the depth branch only."""
    if depth_stage:
        with autocast(config, batch["rgb_forward"].device):
            log_depth = _depth_branch(model)(batch["rgb_forward"], batch["rgb_tilted"])
        return depth_objective(log_depth, batch["log_depth"], config)
    return objective(_forward(model, batch, config), batch, terrain, method, config)


def train_step(model: nn.Module, batch: dict[str, torch.Tensor], optimizer: torch.optim.Optimizer,
               scheduler: torch.optim.lr_scheduler.LRScheduler, terrain: LossTerrain, method: Method,
               config: TrainConfig, *, depth_stage: bool = False, depth_frozen: bool = False) -> dict[str, float]:
    """One optimisation step on one batch; returns the loss terms as floats."""
    model.train()
    if depth_frozen:
        set_depth_frozen(model, True)
    terms = _terms(model, batch, terrain, method, config, depth_stage)
    optimizer.zero_grad(set_to_none=True)
    terms["total"].backward()
    if depth_stage and isinstance(model, nn.parallel.DistributedDataParallel):
        _average_gradients(model.module.depth)  # the depth stage bypasses DDP's forward and its all-reduce
    optimizer.step()
    scheduler.step()
    return {k: float(v.detach()) for k, v in terms.items()}


def train_epoch(model: nn.Module, batches: Any, optimizer: torch.optim.Optimizer,
                scheduler: torch.optim.lr_scheduler.LRScheduler, terrain: LossTerrain, method: Method,
                config: TrainConfig, device: torch.device, *, depth_stage: bool = False,
                depth_frozen: bool = False) -> dict[str, float]:
    """One pass of :func:`train_step` over ``batches`` (a tqdm bar over a DataLoader, which shows
    the running losses); returns the mean of each term over the batches."""
    sums: dict[str, float] = {}
    count = 0
    for batch in batches:
        batch = _to(batch, device)
        terms = train_step(model, batch, optimizer, scheduler, terrain, method, config,
                           depth_stage=depth_stage, depth_frozen=depth_frozen)
        for k, v in terms.items():
            sums[k] = sums.get(k, 0.0) + v
        count += 1
        batches.set_postfix(loss=f"{terms['total']:.4g}", depth=f"{terms['depth']:.2e}")
    return {k: v / max(count, 1) for k, v in sums.items()}


@torch.no_grad()
def validate(model: nn.Module, loader: Iterable[dict[str, torch.Tensor]], terrain: LossTerrain,
             method: Method, config: TrainConfig, device: torch.device | str = "cpu", *,
             depth_stage: bool = False) -> dict[str, float]:
    """Sample-weighted mean of each loss term over ``loader``, in eval mode."""
    model.eval()
    sums: dict[str, float] = {}
    count = 0
    for batch in loader:
        batch = _to(batch, torch.device(device))
        n = batch["label"].shape[0]
        for k, v in _terms(model, batch, terrain, method, config, depth_stage).items():
            sums[k] = sums.get(k, 0.0) + float(v) * n
        count += n
    return {k: v / max(count, 1) for k, v in sums.items()}


def training_config(data_config: NoeConfig, preset_name: str | None = None) -> NoeConfig:
    """The run's configuration before overrides: the dataset's camera, expert and data, the preset's
    (default: the dataset's) policy and training."""
    chosen = preset(preset_name or data_config.preset)
    return replace(data_config, preset=chosen.preset, policy=chosen.policy, train=chosen.train)


def loss_files(out: str | Path) -> tuple[Path, Path]:
    """Where the per-epoch CSV and the loss-curve PNG of checkpoint ``out`` go."""
    out = Path(out)
    return out.with_suffix(".losses.csv"), out.with_suffix(".losses.png")


def write_history(history: list[dict[str, float]], out: str | Path) -> None:
    """The per-epoch losses as CSV and a loss-curve PNG (the total and each term, train solid and
    validation dashed, on one log axis)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    csv_path, png_path = loss_files(out)
    columns = list(dict.fromkeys(k for row in history for k in row))  # a depth stage logs fewer terms
    with atomic_path(csv_path) as tmp, open(tmp, "w", newline="") as f:  # a reader never sees half a file
        writer = csv.DictWriter(f, fieldnames=columns, restval="")
        writer.writeheader()
        writer.writerows(history)
    epochs = [row["epoch"] for row in history]
    names = ["total", *(t for t in LOSS_TERMS if f"train_{t}" in columns)]
    fig, ax = plt.subplots(figsize=(7, 4))
    for k, name in enumerate(names):
        for split, style in (("train", "-"), ("val", "--")):
            ax.plot(epochs, [max(row.get(f"{split}_{name}", math.nan), 1e-12) for row in history], style,
                    color=f"C{k}", label=f"{split} {name}", linewidth=2.0 if name == "total" else 1.0)
    depth_epochs = sum(1 for row in history if row.get("depth_stage"))
    if depth_epochs:
        ax.axvline(depth_epochs + 0.5, color="0.5", lw=0.8, ls=":", label="depth stage ends")
    ax.set(yscale="log", xlabel="epoch", ylabel="loss (terms unweighted, total weighted)", title=f"training {Path(out).name}")
    ax.legend(fontsize=7, ncol=2)
    fig.savefig(png_path, dpi=80)
    plt.close(fig)


def _distributed() -> tuple[int, int, torch.device]:
    """(rank, world size, device); initialises the process group only under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return 0, 1, torch.device("cuda" if torch.cuda.is_available() else "cpu")
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    local = int(os.environ.get("LOCAL_RANK", "0"))
    device = torch.device(f"cuda:{local}") if torch.cuda.is_available() else torch.device("cpu")
    if device.type == "cuda":
        torch.cuda.set_device(device)
    return dist.get_rank(), world, device


def _resume_state(out: Path, config: NoeConfig, method: Method, terrain_id: str, dataset_id: str
                  ) -> dict[str, Any]:
    ckpt = load_checkpoint(out, preset=config.preset, method=method)
    if "optimizer" not in ckpt:
        raise NoeError(f"cannot resume {out}: it is a shipped checkpoint without the optimizer's state")
    if (ckpt["config"].policy, ckpt["config"].camera) != (config.policy, config.camera):
        raise NoeError(f"cannot resume {out}: it holds another network or camera than this run's configuration")
    for key, expected in (("terrain_id", terrain_id), ("dataset_id", dataset_id)):
        if ckpt[key] != expected:
            raise NoeError(f"cannot resume {out}: it was trained with {key} {ckpt[key]}, this data has {expected}")
    return ckpt


def _depth_branch_config(config: NoeConfig) -> tuple[Any, ...]:
    """What the depth branch and its stage depend on: the camera and the branch's own layers (it is
    built first and trained alone, so the planning branch's layout does not change it)."""
    policy = config.policy
    return config.camera, policy.encoder, policy.widths, policy.blocks


def _depth_stage_from(source: Path, config: NoeConfig, terrain_id: str, dataset_id: str) -> dict[str, Any]:
    """A checkpoint whose depth stage can stand in for this run's: same data, depth branch and stage."""
    ckpt = load_checkpoint(source, preset=config.preset)
    tc, other = config.train, ckpt["config"].train
    same = (_depth_branch_config(ckpt["config"]) == _depth_branch_config(config)
            and (other.depth_epochs, other.seed, other.batch_size, other.lr, other.val_fraction, other.precision)
            == (tc.depth_epochs, tc.seed, tc.batch_size, tc.lr, tc.val_fraction, tc.precision))
    if not same or (ckpt["terrain_id"], ckpt["dataset_id"]) != (terrain_id, dataset_id):
        raise NoeError(f"cannot take the depth stage of {source}: it was trained on other data or with another "
                       "depth branch or depth stage")
    if ckpt["epoch"] < tc.depth_epochs:
        raise NoeError(f"cannot take the depth stage of {source}: it has finished {ckpt['epoch']} of its "
                       f"{tc.depth_epochs} depth epochs")
    return ckpt


def fit(dataset: Dataset, config: NoeConfig, *, method: Method, out: str | Path, resume: bool = False,
        progress: bool = True, depth_from: str | Path | None = None, until_epoch: int | None = None
        ) -> dict[str, Any]:
    """Train (or resume) a policy to ``config.train.total_epochs`` epochs; returns the last checkpoint.

    With ``TrainConfig.depth_epochs`` the first epochs train the depth branch alone and the joint
    training then keeps it frozen. ``depth_from`` (a checkpoint of the same data, network and depth
    stage, e.g. the other method's) supplies that stage instead of training it again: its depth
    branch and depth-stage history are taken over, which gives the same result as training it here.

    ``dataset`` is a ``models.data.dataset.NoeDataset``, a ``MultiTerrainDataset`` or anything with
    their items and their ``terrains``, ``terrain_id``, ``dataset_id`` and ``sample_trajectories``
    attributes.
    """
    from tqdm import tqdm

    if method not in METHODS:
        raise NoeError(f"unknown method {method!r}: choose ours or bc")
    out = Path(out)
    rank, world, device = _distributed()
    tc = config.train
    torch.manual_seed(tc.seed)
    terrain_id, dataset_id = dataset.terrain_id, dataset.dataset_id  # type: ignore[attr-defined]  # NoeDataset's attributes (docstring)
    train_idx, val_idx = split_indices(dataset.sample_trajectories, tc.val_fraction, tc.seed)  # type: ignore[attr-defined]  # likewise
    train_set, val_set = Subset(dataset, train_idx), Subset(dataset, val_idx)
    sampler: DistributedSampler | None = DistributedSampler(train_set, world, rank, seed=tc.seed) if world > 1 else None
    val_loader = DataLoader(val_set, batch_size=tc.batch_size)
    steps_per_epoch = -(-len(train_set) // (tc.batch_size * world))
    model = build_policy(config).to(device)
    optimizer, scheduler = make_optimizer(model, tc, (tc.depth_epochs * steps_per_epoch, tc.epochs * steps_per_epoch))
    history: list[dict[str, float]] = []
    if resume:
        ckpt = _resume_state(out, config, method, terrain_id, dataset_id)
        model.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        history = list(ckpt["history"])
    elif depth_from is not None and tc.depth_epochs > 0:
        source = _depth_stage_from(Path(depth_from), config, terrain_id, dataset_id)
        model.depth.load_state_dict({k[len("depth."):]: v for k, v in source["model"].items() if k.startswith("depth.")})
        history = [dict(row) for row in source["history"][: tc.depth_epochs]]
        scheduler.last_epoch = tc.depth_epochs * steps_per_epoch  # the joint stage starts at factor 1, as the lr is
    net: nn.Module = model
    wrapped_frozen: bool | None = None
    terrain = LossTerrain.of(dataset.terrains, device, tc.clearance_radius_m,  # type: ignore[attr-defined]  # likewise
                             config.expert)
    ckpt = {"config": config, "method": method, "terrain_id": terrain_id, "dataset_id": dataset_id,
            "model": model.state_dict(), "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(), "epoch": len(history), "history": history}
    last = tc.total_epochs if until_epoch is None else min(until_epoch, tc.total_epochs)
    for epoch in range(len(history), last):
        depth_stage = epoch < tc.depth_epochs
        frozen = tc.depth_epochs > 0 and not depth_stage
        set_depth_frozen(model, frozen)
        if world > 1 and wrapped_frozen != frozen:
            # DDP registers the parameters that require gradients when it is built: built again once
            # the depth branch is frozen, so that its parameters are left out of the all-reduce.
            net, wrapped_frozen = nn.parallel.DistributedDataParallel(model), frozen
        if frozen and not isinstance(train_set.dataset, WithDepth):
            with_depth = WithDepth(dataset, predict_depth(model, dataset, tc, device))
            train_set, val_set = Subset(with_depth, train_idx), Subset(with_depth, val_idx)
            val_loader = DataLoader(val_set, batch_size=tc.batch_size)
            if sampler is not None:
                sampler = DistributedSampler(train_set, world, rank, seed=tc.seed)
        if sampler is not None:
            sampler.set_epoch(epoch)
        shuffle = torch.Generator().manual_seed(tc.seed + epoch)
        loader = DataLoader(train_set, batch_size=tc.batch_size, sampler=sampler,
                            shuffle=sampler is None, generator=None if sampler else shuffle)
        stage = "depth" if depth_stage else method
        bar = tqdm(loader, desc=f"{stage} epoch {epoch + 1}/{tc.total_epochs}", disable=not progress or rank != 0,
                   leave=False, unit="batch")
        train = train_epoch(net, bar, optimizer, scheduler, terrain, method, tc, device, depth_stage=depth_stage,
                            depth_frozen=frozen)
        if rank == 0:
            val = validate(model, val_loader, terrain, method, tc, device, depth_stage=depth_stage)
            row: dict[str, float] = {"epoch": epoch + 1, "lr": float(scheduler.get_last_lr()[0]),
                                     "depth_stage": float(depth_stage), "threads": float(torch.get_num_threads())}
            row |= {f"train_{k}": v for k, v in train.items()}
            row |= {f"val_{k}": v for k, v in val.items()}
            history.append(row)
            ckpt.update(model=model.state_dict(), optimizer=optimizer.state_dict(),
                        scheduler=scheduler.state_dict(), epoch=epoch + 1, history=history)
            save_checkpoint(out, ckpt)
            write_history(history, out)
            if progress:
                tqdm.write(f"{stage} epoch {epoch + 1}/{tc.total_epochs}: train {row['train_total']:.4g} "
                           f"val {row['val_total']:.4g}")
        if world > 1:
            torch.distributed.barrier()
    if world > 1:
        torch.distributed.destroy_process_group()
    return ckpt
