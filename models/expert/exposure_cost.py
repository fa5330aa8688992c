"""The expert's exposure cost: how much of a motion the observers see, for ``gamma * exposed length``.

A point (x, y, z) counts as exposed when z is at least the *exposure floor* at (x, y), the bilinear
value of :func:`terrains.viewshed.exposure_floor` (the lowest altitude at which any observer sees
it). The floor is computed once per plan over the planner's search window (about 0.2 s for three
observers around a 100 m request on the default terrain), then looked up on plain Python lists as
the layers are (:mod:`models.expert.validity`): ``motionCost`` runs tens of thousands of times a
second, in C++'s loop.

A motion is scored on its chord: ``ceil(length / EXPOSURE_SAMPLE_M)`` equal pieces (at most
:data:`MAX_SAMPLES`), each exposed or not at its middle, z linear along it as on the Owen curve.
The Owen curve strays from its chord where it turns (measured: up to 4.4 m with a 3 m turn radius,
when a state's heading points away from the other state), so the floor is first lowered to its
minimum within one turn diameter (``2 * turn_radius_m``) of each node: a chord counts as exposed
where the curve beside it may be. That makes the term cautious near the edge of what is seen; the
evaluation measures exposure on the flown samples with the exact sight lines
(:func:`terrains.path_exposure.path_exposure`), never with this term.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.ndimage import minimum_filter

from terrains.elevation_map import ElevationMap
from terrains.observers import Observer
from terrains.polyline import segment_lengths
from terrains.viewshed import Window, exposure_floor

EXPOSURE_SAMPLE_M = 2.0
"""Piece of a motion scored by one lookup: two cells of the default map ..."""
MAX_SAMPLES = 24
"""... up to this many pieces a motion (longer motions get longer pieces): RRT* scores some 100
motions per iteration, averaging 90 m around a 100 m request, so this bounds the term's cost."""


class ExposureFloor:
    """The exposure floor over one search window, for scalar and vectorised lookups."""

    def __init__(self, emap: ElevationMap, observers: Sequence[Observer], window: Window,
                 spread_m: float = 0.0) -> None:
        self.observers = tuple(observers)
        self.window = window
        floor = exposure_floor(emap, self.observers, window).astype(np.float32)
        res = emap.resolution_m
        ny, nx = emap.shape
        self._c0 = max(0, min(nx - 2, int(window[0] // res)))
        self._r0 = max(0, min(ny - 2, int(window[1] // res)))
        c1, r1 = min(nx, int(math.ceil(window[2] / res)) + 2), min(ny, int(math.ceil(window[3] / res)) + 2)
        reach = int(spread_m // res)
        if reach > 0:  # lower each node's floor to the lowest within spread_m (a disk)
            di, dj = np.mgrid[-reach:reach + 1, -reach:reach + 1]
            floor[self._r0:r1, self._c0:c1] = minimum_filter(floor[self._r0:r1, self._c0:c1],
                                                             footprint=di**2 + dj**2 <= reach**2, mode="nearest")
        self.floor = emap.with_elevations(floor)
        """The whole map's floor, spread; never seen outside the window."""
        crop = floor[self._r0:r1, self._c0:c1]
        self._ny, self._nx = crop.shape
        self._res = res
        self._grid = [float(v) for v in crop.ravel()]

    def exposed_fraction(self, x1: float, y1: float, z1: float, x2: float, y2: float, z2: float,
                         length: float) -> float:
        """Share of the chord from (x1, y1, z1) to (x2, y2, z2) that is exposed, by its pieces' middles.

        Both ends must lie in the window (so does the chord, between them); a point on the map's last
        row or column is looked up in the cell below it.
        """
        n = min(MAX_SAMPLES, max(1, math.ceil(length / EXPOSURE_SAMPLE_M)))
        inv = 1.0 / self._res
        u, v = x1 * inv - self._c0, y1 * inv - self._r0
        du, dv, dz = (x2 - x1) * inv / n, (y2 - y1) * inv / n, (z2 - z1) / n
        u, v, z = u + 0.5 * du, v + 0.5 * dv, z1 + 0.5 * dz
        g, nx = self._grid, self._nx
        j_max, i_max = nx - 2, self._ny - 2
        seen = 0
        for _ in range(n):
            j, i = int(u), int(v)
            j = j if j < j_max else j_max
            i = i if i < i_max else i_max
            fu, fv = u - j, v - i
            k = i * nx + j
            south = g[k] + (g[k + 1] - g[k]) * fu
            north = g[k + nx] + (g[k + nx + 1] - g[k + nx]) * fu
            if z >= south + (north - south) * fv:
                seen += 1
            u += du
            v += dv
            z += dz
        return seen / n

    def exposed_length(self, positions: np.ndarray) -> float:
        """Exposed length of a polyline, each segment judged at its middle (for densely sampled paths)."""
        p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        if len(p) < 2:
            return 0.0
        mid = 0.5 * (p[1:] + p[:-1])
        exposed = mid[:, 2] >= np.asarray(self.floor.elevation(mid[:, 0], mid[:, 1]))
        return float((segment_lengths(p) * exposed).sum())
