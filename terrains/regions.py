"""The paper's split of one terrain: a quarter to collect data on, the rest to evaluate on.

"We collect expert demonstrations on 1/4 of the terrain and use the full terrain for testing";
the evaluation pairs are drawn "only in the unseen part". We name the south-west quarter
``train`` and the other three quarters ``unseen``: an L-shaped region, so a :class:`Region` is a
union of axis-aligned rectangles. An optional ``margin_m`` keeps samples away from the map edge
(and, for ``unseen``, off the boundary with the training quarter) so that a vehicle placed there
still sees terrain in front of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .elevation_map import ElevationMap, TerrainError

Rect = tuple[float, float, float, float]
"""(x_min, y_min, x_max, y_max) in metres."""


@dataclass(frozen=True)
class Region:
    """A named part of the map: a union of disjoint axis-aligned rectangles."""

    name: str
    """What the region is for, e.g. ``"train"`` or ``"unseen"``."""
    rects: tuple[Rect, ...]
    """The disjoint rectangles, each (x_min, y_min, x_max, y_max) in metres."""

    def __post_init__(self) -> None:
        if not self.rects:
            raise TerrainError(f"region {self.name!r} has no area")
        for r in self.rects:
            if not (r[0] < r[2] and r[1] < r[3]):
                raise TerrainError(f"region {self.name!r}: empty rectangle {r}")

    @property
    def bounds(self) -> Rect:
        """The bounding box (x_min, y_min, x_max, y_max) of the whole region."""
        a = np.asarray(self.rects)
        return (float(a[:, 0].min()), float(a[:, 1].min()), float(a[:, 2].max()), float(a[:, 3].max()))

    @property
    def area_m2(self) -> float:
        return float(sum((r[2] - r[0]) * (r[3] - r[1]) for r in self.rects))

    def contains(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray | bool:
        """Whether each (x, y) lies in the region (rectangle borders included)."""
        x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        inside = np.zeros(np.broadcast(x, y).shape, dtype=bool)
        for x0, y0, x1, y1 in self.rects:
            inside |= (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
        return bool(inside) if inside.ndim == 0 else inside

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` points uniform over the region's area, (n, 2) metres."""
        areas = np.array([(r[2] - r[0]) * (r[3] - r[1]) for r in self.rects])
        which = rng.choice(len(self.rects), size=n, p=areas / areas.sum())
        lo = np.asarray(self.rects)[which, :2]
        hi = np.asarray(self.rects)[which, 2:]
        return lo + rng.random((n, 2)) * (hi - lo)


@dataclass(frozen=True)
class TerrainSplit:
    """The data-collection quarter and the unseen rest of one map."""

    train: Region
    """The south-west quarter, where expert trajectories are collected."""
    unseen: Region
    """The other three quarters, where policies are evaluated."""

    @classmethod
    def of(cls, emap: ElevationMap, margin_m: float = 0.0) -> TerrainSplit:
        """Split ``emap`` at its centre lines; ``margin_m`` shrinks both regions away from edges."""
        sx, sy = emap.size_m
        hx, hy, m = sx / 2.0, sy / 2.0, float(margin_m)
        if not (np.isfinite(m) and 0.0 <= m < min(hx, hy) / 2.0):
            raise TerrainError(f"margin_m must be in [0, {min(hx, hy) / 2.0:g}) m for this map, got {margin_m}")
        train = Region("train", ((m, m, hx - m, hy - m),))
        unseen = Region("unseen", ((hx + m, m, sx - m, hy - m), (m, hy + m, sx - m, sy - m)))
        return cls(train, unseen)
