"""``noe collect --inspect``: counts of a dataset and a contact sheet a person can check it by.

One row per sample, spread evenly over the dataset: the forward RGB, the tilted RGB, the log
depth, a top-down map of the terrain with the expert path, the sample's pose, heading vector and
labels, and the path's altitude profile over the terrain with the labels on it. If labels lie on
the path ahead of the vehicle, the depth matches the forward image, and the tilted image shows the
ground nearer than the forward one, the data is right.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from terrains.polyline import arc_length

from ..policy.processing import heading_metres, log_depth
from .storage import DatasetReader, read_meta


def dataset_counts(dataset: DatasetReader) -> dict[str, Any]:
    """What a dataset holds, as a JSON-able summary."""
    per_path = np.bincount(dataset.sample_trajectories, minlength=len(dataset.files))
    meta = read_meta(dataset.root)
    cam = dataset.config.camera
    return {
        "trajectories": len(dataset.files),
        "skipped_pairs": len(list(dataset.root.glob("traj_*.skip"))),
        "samples": len(dataset),
        "samples_per_trajectory": ({"mean": float(per_path.mean()), "min": int(per_path.min()),
                                    "max": int(per_path.max())} if len(per_path) else None),
        "image": [cam.height, cam.width],
        "preset": dataset.config.preset,
        "terrain_id": meta["terrain"]["id"],
        "dataset_id": dataset.dataset_id,
    }


def contact_sheet(dataset: DatasetReader, out: str | Path, rows: int = 6) -> Path:
    """Write the contact sheet PNG of ``rows`` samples; returns its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    picks = np.unique(np.linspace(0, len(dataset) - 1, min(rows, len(dataset))).round().astype(int))
    fig, axes = plt.subplots(len(picks), 5, figsize=(15, 3 * len(picks)), squeeze=False)
    titles = ("RGB forward", "RGB tilted", f"log depth / {dataset.config.data.log_depth_scale:g}",
              "top view: path, pose, labels", "altitude profile")
    for row, index in enumerate(picks):
        k, sample_row = dataset.locate(int(index))
        _draw_row(axes[row], dataset, dataset.trajectory(k), sample_row)
        axes[row, 0].set_ylabel(f"sample {index}")
    for ax, title in zip(axes[0], titles, strict=True):
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def _draw_row(axes: Any, dataset: DatasetReader, traj: dict[str, np.ndarray], k: int) -> None:
    emap = dataset.terrain
    axes[0].imshow(traj["rgb_forward"][k])
    axes[1].imshow(traj["rgb_tilted"][k])
    scale = dataset.config.data.log_depth_scale
    axes[2].imshow(log_depth(traj["depth_m"][k], scale), cmap="viridis", vmin=0.0,
                   vmax=float(log_depth(dataset.config.camera.max_depth_m, scale)))
    for ax in axes[:3]:
        ax.set_xticks([])
        ax.set_yticks([])

    path, labels, position = traj["path"], traj["label_world"][k], traj["position"][k]
    lo, hi = path[:, :2].min(0) - 20, path[:, :2].max(0) + 20
    sx, sy = emap.size_m
    lo, hi = np.maximum(lo, 0), np.minimum(hi, [sx, sy])
    axes[3].imshow(emap.elevations, origin="lower", cmap="terrain", extent=(0, sx, 0, sy))
    axes[3].plot(path[:, 0], path[:, 1], "w-", lw=1)
    axes[3].plot(labels[:, 0], labels[:, 1], "r.", ms=6)
    axes[3].plot(*position[:2], "ko", ms=5)
    yaw = float(traj["yaw"][k])
    hx, hy = heading_metres(traj["heading"][k], dataset.config.data.heading_scale)[:2]
    c, s = np.cos(yaw), np.sin(yaw)
    axes[3].arrow(*position[:2], c * hx - s * hy, s * hx + c * hy, color="k", width=0.3, length_includes_head=True)
    axes[3].set_xlim(lo[0], hi[0])
    axes[3].set_ylim(lo[1], hi[1])
    axes[3].set_aspect("equal")

    s_path = arc_length(path)
    axes[4].fill_between(s_path, emap.z_min, np.asarray(emap.elevation(path[:, 0], path[:, 1])), color="tan")
    axes[4].plot(s_path, path[:, 2], "b-", lw=1)
    s_now = s_path[np.argmin(np.linalg.norm(path - position, axis=1))]
    s_labels = s_now + arc_length(np.vstack([position, labels]))[1:]
    axes[4].plot(s_labels, labels[:, 2], "r.", ms=6)
    axes[4].plot(s_now, position[2], "ko", ms=5)
    axes[4].set_xlabel("arc length (m)")
    axes[4].set_ylabel("z (m)")
