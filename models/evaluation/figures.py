"""The evaluation's figures: paths over a shaded terrain map (paper Figures 1–2), altitude profiles
along a path, ground-truth vs predicted depth (paper Figure 6), and exposure against height above
the terrain. Matplotlib, Agg backend, PNG: each ``*_figure`` function builds a figure (what the
tests inspect), :func:`write_figures` and :func:`write_closed_loop_figures` save them.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from terrains.elevation_map import ElevationMap
from terrains.errors import NoeError
from terrains.polyline import arc_length, densify
from terrains.regions import TerrainSplit

from ..policy.processing import log_depth
from .metrics import PairResult

if TYPE_CHECKING:
    from matplotlib.figure import Figure

PLANNER_COLOURS = {"expert": "#222222", "bc": "#1f77b4", "ours": "#d62728"}
"""Fixed colours so every figure shows a planner alike; other names take the default cycle."""


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _colour(name: str, i: int) -> str:
    return PLANNER_COLOURS.get(name, f"C{(i + 2) % 10}")


def paths_map_figure(emap: ElevationMap, by_planner: dict[str, list[PairResult]], *,
                     title: str = "Planned paths on the unseen part of the terrain") -> Figure:
    """Every planner's paths, top-down over the hill-shaded terrain, start and goal marked."""
    from matplotlib.colors import LightSource
    from matplotlib.patches import Rectangle

    plt = _pyplot()
    sx, sy = emap.size_m
    shade = LightSource(azdeg=315, altdeg=45).shade(emap.elevations, cmap=plt.get_cmap("terrain"),
                                                    vert_exag=2.0, blend_mode="soft",
                                                    dx=emap.resolution_m, dy=emap.resolution_m)
    fig, ax = plt.subplots(figsize=(8, 8))
    ax.imshow(shade, origin="lower", extent=(0, sx, 0, sy))
    for i, (name, results) in enumerate(by_planner.items()):
        for k, r in enumerate(results):
            if len(r.path.positions) >= 2:
                p = r.path.positions
                ax.plot(p[:, 0], p[:, 1], color=_colour(name, i), lw=1.4, label=name if k == 0 else None)
    x0, y0, x1, y1 = TerrainSplit.of(emap).train.bounds
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, hatch="//", ec="0.3", lw=0.8,
                           label="training quarter"))
    first = next(iter(by_planner.values()))
    starts = np.array([r.pair.start for r in first])
    goals = np.array([r.pair.goal for r in first])
    ax.scatter(starts[:, 0], starts[:, 1], marker="o", s=18, c="white", edgecolors="k", zorder=3, label="start")
    ax.scatter(goals[:, 0], goals[:, 1], marker="*", s=60, c="gold", edgecolors="k", zorder=3, label="goal")
    for r in first:
        ax.annotate(str(r.pair.index), r.pair.start[:2], fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.set(xlabel="x east (m)", ylabel="y north (m)", title=title, xlim=(0, sx), ylim=(0, sy))
    ax.legend(loc="upper right", fontsize=8)
    return fig


def altitude_profiles_figure(emap: ElevationMap, by_planner: dict[str, list[PairResult]],
                             max_pairs: int = 4) -> Figure:
    """z along horizontal arc length for the first pairs, each planner over the terrain under it."""
    plt = _pyplot()
    n = min(max_pairs, len(next(iter(by_planner.values()))))
    fig, axes = plt.subplots(n, 1, figsize=(8, 2.6 * n), squeeze=False, constrained_layout=True)
    for row in range(n):
        ax = axes[row, 0]
        for i, (name, results) in enumerate(by_planner.items()):
            p = results[row].path.positions
            if len(p) < 2:
                continue
            dense = densify(p, 0.5)
            s = arc_length(dense, horizontal=True)
            ground = np.asarray(emap.elevation(dense[:, 0], dense[:, 1]))
            ax.plot(s, dense[:, 2], color=_colour(name, i), lw=1.6, label=name)
            ax.plot(s, ground, color=_colour(name, i), lw=0.8, ls="--")
        ax.set(ylabel="z (m)", title=f"pair {row}: path (solid) and terrain under it (dashed)")
        ax.legend(fontsize=8, loc="best")
    axes[-1, 0].set_xlabel("horizontal distance along the path (m)")
    return fig


def depth_figure(results: list[PairResult], *, log_depth_scale: float, pair: int = 0) -> Figure:
    """Ground-truth vs predicted scaled log depth at a pair's start, and their absolute difference."""
    plt = _pyplot()
    images = results[pair].depth_images
    if images is None:
        raise NoeError(f"pair {pair} of {results[pair].planner} has no depth images to plot")
    depth_m, predicted = images
    truth = log_depth(depth_m, log_depth_scale)
    error = np.abs(predicted - truth)
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.6))
    vmin, vmax = float(truth.min()), float(truth.max())
    for ax, image, title in ((axes[0], truth, f"ground truth log depth / {log_depth_scale:g}"),
                             (axes[1], predicted, f"predicted log depth / {log_depth_scale:g}")):
        im = ax.imshow(image, cmap="viridis", vmin=vmin, vmax=vmax)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.colorbar(im, ax=axes[:2], shrink=0.8)
    im = axes[2].imshow(error, cmap="magma")
    axes[2].set_title(f"|error|: mean {error.mean():.4f}, max {error.max():.4f}", fontsize=9)
    axes[2].axis("off")
    fig.colorbar(im, ax=axes[2], shrink=0.8)
    fig.suptitle(f"{results[pair].planner}, pair {pair}")
    return fig


def exposure_vs_height_figure(emap: ElevationMap, by_planner: dict[str, list[PairResult]]) -> Figure:
    """Does flying lower hide the vehicle? Share seen per height bin, and each path's exposure."""
    from .exposure_study import HEIGHT_BINS_M, height_samples

    plt = _pyplot()
    samples = height_samples(emap, by_planner)
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    edges = np.asarray(HEIGHT_BINS_M)
    index = np.digitize(samples["agl"], edges) - 1
    shares = [np.average(samples["seen"][index == k], weights=samples["weight"][index == k])
              if (index == k).any() else np.nan for k in range(len(edges) - 1)]
    left.bar(edges[:-1], shares, width=np.diff(edges), align="edge", color="#888888", edgecolor="k")
    left.set(xlabel="height above terrain (m)", ylabel="share of path seen", ylim=(0, 1),
             title="every sample of every path, by height")
    for i, (name, results) in enumerate(by_planner.items()):
        pts = [(r.metrics.mean_agl_m, r.metrics.exposure_share) for r in results
               if r.metrics.exposure_share is not None and np.isfinite(r.metrics.exposure_share)]
        if pts:
            h, e = np.array(pts).T
            right.scatter(h, e, s=22, color=_colour(name, i), label=name, edgecolors="k", linewidths=0.4)
    right.set(xlabel="mean height above terrain of the path (m)", ylabel="exposure (share of length seen)",
              ylim=(-0.02, 1.02), title="one point per path and planner")
    right.legend(fontsize=8)
    fig.suptitle("Exposure to the pairs' observers against height above the terrain")
    return fig


def _save(fig: Figure, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def write_figures(emap: ElevationMap, by_planner: dict[str, list[PairResult]], out_dir: Path, *,
                  log_depth_scales: dict[str, float]) -> list[Path]:
    """All figures of an evaluation into ``out_dir``; one depth figure per policy, in its own depth scale."""
    written = [_save(paths_map_figure(emap, by_planner), out_dir / "paths_map.png"),
               _save(altitude_profiles_figure(emap, by_planner), out_dir / "altitude_profiles.png")]
    if any(r.pair.observers for results in by_planner.values() for r in results):
        written.append(_save(exposure_vs_height_figure(emap, by_planner), out_dir / "exposure_vs_height.png"))
    for name, results in by_planner.items():
        if results and results[0].depth_images is not None:
            figure = depth_figure(results, log_depth_scale=log_depth_scales[name])
            written.append(_save(figure, out_dir / f"depth_{name}.png"))
    return written


def write_closed_loop_figures(emap: ElevationMap, closed: dict[str, dict[str, list[PairResult]]],
                              out_dir: Path) -> list[Path]:
    """The closed-loop paths over the map (every policy, each guard in its own colour) and the altitude
    profiles of ``ours`` (or the first policy) raw and with each guard."""
    runs = {f"{name} ({guard})": rs for name, by_guard in closed.items() for guard, rs in by_guard.items()}
    focus = "ours" if "ours" in closed else next(iter(closed))
    profiles = {f"{focus} ({guard})": rs for guard, rs in closed[focus].items()}
    title = "Closed loop (receding horizon) on the unseen part of the terrain"
    return [_save(paths_map_figure(emap, runs, title=title), out_dir / "closed_loop_paths.png"),
            _save(altitude_profiles_figure(emap, profiles), out_dir / "closed_loop_profiles.png")]
