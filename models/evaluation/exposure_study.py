"""The evaluation's exposure study: observers per pair, each planner's exposure, whether lower hides.

Protocol (ours: the paper measures height, never being seen):

- Each pair gets :data:`OBSERVERS_PER_PAIR` observers on the ground (eye 2 m up), uniform over the
  disc of :data:`OBSERVER_RADIUS_M` around the pair's midpoint (redrawn when off the map), from a
  random stream of their own (``seed``, pair index): adding observers changes no pair.
- A planner's exposure on a pair is :func:`terrains.path_exposure.path_exposure` of its path (the share
  of length at least one observer sees, and the mean number seeing it); averages run over the pairs
  it answered with a path, like the other columns. The expert plans without them (the paper's NOE
  cost): this measures how well nap-of-the-earth flight hides, not a planner told where to hide.
- *Does flying lower hide the vehicle?* Over every sample of every planner's paths: the share seen
  in bins of height above the terrain, the correlation of a sample's height with being seen
  (point-biserial), and across paths the Pearson and Spearman correlations of mean height with
  exposure.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from terrains.elevation_map import ElevationMap
from terrains.observers import DEFAULT_HEIGHT_M, Observer
from terrains.path_exposure import path_exposure

from .metrics import PairResult

OBSERVERS_PER_PAIR = 3
"""Observers seeded around each evaluation pair."""
OBSERVER_RADIUS_M = 400.0
"""They stand within this distance of the pair's midpoint."""
HEIGHT_BINS_M = (0.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0, 16.0, 20.0, 30.0)
"""Edges of the height-above-terrain bins of the exposure-against-height table."""


def seed_observers(emap: ElevationMap, centre: np.ndarray, rng: np.random.Generator, *,
                   n: int = OBSERVERS_PER_PAIR, radius_m: float = OBSERVER_RADIUS_M,
                   height_m: float = DEFAULT_HEIGHT_M, accept: Callable[[Observer], bool] | None = None,
                   tries: int = 2000) -> tuple[Observer, ...]:
    """``n`` observers uniform over the disc of ``radius_m`` around ``centre`` (x, y), on the map.

    ``accept`` filters candidates (a study's own rule); fewer than ``n`` come back when ``tries``
    candidates do not yield ``n``.
    """
    chosen: list[Observer] = []
    for _ in range(tries if n > 0 else 0):
        r, bearing = radius_m * np.sqrt(rng.uniform()), rng.uniform(-np.pi, np.pi)
        x, y = float(centre[0] + r * np.cos(bearing)), float(centre[1] + r * np.sin(bearing))
        if not emap.contains(x, y):
            continue
        observer = Observer(x, y, height_m)
        if accept is None or accept(observer):
            chosen.append(observer)
            if len(chosen) == n:
                break
    return tuple(chosen)


def exposure_summary(planned: list[PairResult]) -> dict[str, float | None]:
    """A planner's exposure columns over the pairs it answered (None when no pair had observers)."""
    shares = [r.metrics.exposure_share for r in planned if r.metrics.exposure_share is not None]
    counts = [r.metrics.mean_observers for r in planned if r.metrics.mean_observers is not None]
    finite = [v for v in shares if np.isfinite(v)]
    return {"avg_exposure_share": float(np.mean(finite)) if finite else None,
            "avg_observers_seeing": float(np.mean([v for v in counts if np.isfinite(v)])) if finite else None}


def height_samples(emap: ElevationMap, by_planner: dict[str, list[PairResult]]) -> dict[str, np.ndarray]:
    """Every exposure sample of every planned path: ``agl`` (m), ``seen`` (bool), ``weight`` (m of path)."""
    agl, seen, weight = [], [], []
    for results in by_planner.values():
        for r in results:
            if not r.pair.observers or len(r.path.positions) < 2:
                continue
            e = path_exposure(r.path.positions, emap, r.pair.observers)
            agl.append(e.points[:, 2] - np.asarray(emap.elevation(e.points[:, 0], e.points[:, 1])))
            seen.append(e.exposed)
            weight.append(e.weights)
    if not agl:
        return {"agl": np.zeros(0), "seen": np.zeros(0, dtype=bool), "weight": np.zeros(0)}
    return {"agl": np.concatenate(agl), "seen": np.concatenate(seen), "weight": np.concatenate(weight)}


def exposure_vs_height(emap: ElevationMap, by_planner: dict[str, list[PairResult]]) -> dict[str, object]:
    """Does flying lower hide the vehicle? Binned shares and correlations, for ``results.json``."""
    from scipy.stats import pearsonr, spearmanr

    samples = height_samples(emap, by_planner)
    agl, seen, weight = samples["agl"], samples["seen"], samples["weight"]
    paths = [(r.metrics.mean_agl_m, r.metrics.exposure_share) for results in by_planner.values() for r in results
             if r.metrics.exposure_share is not None and np.isfinite(r.metrics.exposure_share)]
    bins = []
    for lo, hi in zip(HEIGHT_BINS_M[:-1], HEIGHT_BINS_M[1:], strict=True):
        inside = (agl >= lo) & (agl < hi)
        if inside.any():
            bins.append({"agl_m": [lo, hi], "seen_share": float(np.average(seen[inside], weights=weight[inside])),
                         "path_m": float(weight[inside].sum())})
    varied = len(agl) > 2 and seen.any() and not seen.all()
    h, e = (np.array(v, dtype=np.float64) for v in zip(*paths, strict=True)) if paths else (np.zeros(0),) * 2
    spread = len(paths) > 2 and np.std(h) > 1e-9 and np.std(e) > 1e-9
    return {
        "samples": int(len(agl)),
        "paths": len(paths),
        "sample_pearson_r": float(pearsonr(agl, seen.astype(float))[0]) if varied else None,
        "path_pearson_r": float(pearsonr(h, e)[0]) if spread else None,
        "path_spearman_r": float(spearmanr(h, e)[0]) if spread else None,
        "seen_share_by_height": bins,
    }
