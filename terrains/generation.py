"""Procedural terrain: seeded hills of the paper's scale that a low path has to weave through.

The paper flew over a Blender terrain of about 820 m x 820 m x 60 m. We make its like from noise,
and, with a larger ``feature_m``, true-size country for a real aircraft (kilometres across):

1. a domain-warped **ridged multifractal** (Musgrave) gives sharp crests and rounded valleys,
   blended with a smooth fractal (fBm) for rolling foothills;
2. a power-law redistribution widens the valley floors and sharpens the peaks (most real relief
   sits low: the paper's mean terrain z is 18.41 m for 60 m of relief);
3. a few passes of **thermal erosion** move material from slopes steeper than a talus angle to
   their lower neighbours, softening cliffs into screes as weathering does;
4. the result is rescaled to ``[0, relief_m]`` and quantised to 2^-10 m (about 1 mm).

Every length of the recipe follows ``feature_m`` (the warp, the octaves down to six grid cells, the
erosion's nominal hill range), so size, grid, feature and relief all multiplied by k give the same
terrain k times larger: a true-size map is the paper's kind of terrain, scaled up, not the paper's
360 m hills tiled over kilometres.

Noise lattices are hashed from integer coordinates, the seed and the octave (no global random
state), feature sizes are in metres and the quantisation absorbs last-bit differences: the
same arguments give the same grid, bit for bit.
"""

from __future__ import annotations

import numpy as np

from .elevation_map import MAX_CELLS, ElevationMap, TerrainError

DEFAULT_SEED = 2024
"""Seed of the embedded default terrain (``terrains/data/default.npz``)."""
DEFAULT_SIZE_M = 820.0
"""Default extent along x and y, the paper's terrain size."""
DEFAULT_RELIEF_M = 60.0
"""Default height from the lowest to the highest node, the paper's relief."""
FEATURE_M = 360.0
"""Default wavelength of the largest hills (the paper's scale); octaves halve it down to a few grid cells."""
NOMINAL_RANGE_M = 100.0
"""Hill range, per ``FEATURE_M`` of feature size, that erosion's talus test sees before the rescale to the relief."""
QUANTUM_M = 2.0**-10
"""Heights are rounded to this step so that the grid is reproducible and compresses well."""

_MASK64 = np.uint64(0xFFFFFFFFFFFFFFFF)


def _hash_unit(i: np.ndarray, j: np.ndarray, salt: int) -> np.ndarray:
    """A float in [0, 1) per integer lattice point (i, j): splitmix64 of the packed coordinates."""
    with np.errstate(over="ignore"):
        h = (i.astype(np.int64).astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)) ^ (
            j.astype(np.int64).astype(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F)
        )
        h = h ^ np.uint64(salt & 0xFFFFFFFFFFFFFFFF)
        h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9) & _MASK64
        h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB) & _MASK64
        h = h ^ (h >> np.uint64(31))
    return (h >> np.uint64(11)).astype(np.float64) * (1.0 / 2.0**53)


def gradient_noise(u: np.ndarray, v: np.ndarray, salt: int) -> np.ndarray:
    """Perlin gradient noise at lattice coordinates (u, v), about [-0.7, 0.7], zero at nodes."""
    fi = np.floor(u)
    fj = np.floor(v)
    fu = u - fi
    fv = v - fj
    # Hash only the lattice nodes the points touch (a few thousand), then gather per point.
    i_lo, j_lo = int(fi.min()), int(fj.min())
    li = np.arange(i_lo, int(fi.max()) + 2)
    lj = np.arange(j_lo, int(fj.max()) + 2)
    gi, gj = np.meshgrid(li, lj, indexing="ij")
    angle = 2.0 * np.pi * _hash_unit(gi, gj, salt)
    cos_l, sin_l = np.cos(angle), np.sin(angle)
    cos_l, sin_l = cos_l.ravel(), sin_l.ravel()
    base = (fi.astype(np.intp) - i_lo) * len(lj) + (fj.astype(np.intp) - j_lo)
    corners = []
    for di, dj in ((0, 0), (1, 0), (0, 1), (1, 1)):
        k = base + (di * len(lj) + dj)
        corners.append(cos_l.take(k) * (fu - di) + sin_l.take(k) * (fv - dj))
    su = fu * fu * fu * (fu * (fu * 6.0 - 15.0) + 10.0)
    sv = fv * fv * fv * (fv * (fv * 6.0 - 15.0) + 10.0)
    bottom = corners[0] + (corners[1] - corners[0]) * su
    top = corners[2] + (corners[3] - corners[2]) * su
    return bottom + (top - bottom) * sv


def _octaves(feature_m: float, resolution_m: float) -> int:
    """Octaves from ``feature_m`` down to about six grid cells (finer detail reads as noise)."""
    return max(1, int(np.floor(np.log2(feature_m / (6.0 * resolution_m)))) + 1)


def fbm(x: np.ndarray, y: np.ndarray, seed: int, wavelength_m: float, octaves: int) -> np.ndarray:
    """Fractal Brownian motion: octaves of gradient noise, each half the size and amplitude."""
    total = np.zeros_like(x)
    amplitude, wl = 1.0, wavelength_m
    for k in range(octaves):
        total += amplitude * gradient_noise(x / wl, y / wl, seed * 1000 + k)
        amplitude *= 0.5
        wl *= 0.5
    return total


def ridged(x: np.ndarray, y: np.ndarray, seed: int, wavelength_m: float, octaves: int) -> np.ndarray:
    """Musgrave's ridged multifractal: creases of |noise| flipped up into crests, detail on the crests."""
    total = np.zeros_like(x)
    weight = np.ones_like(x)
    amplitude, wl = 1.0, wavelength_m
    for k in range(octaves):
        signal = (1.0 - np.abs(gradient_noise(x / wl, y / wl, seed * 1000 + 500 + k))) ** 2
        signal *= weight
        weight = np.clip(signal * 2.0, 0.0, 1.0)
        total += amplitude * signal
        amplitude *= 0.5
        wl *= 0.5
    return total


def thermal_erosion(z: np.ndarray, resolution_m: float, talus: float = 0.75, iterations: int = 40) -> np.ndarray:
    """Move half the excess height across every 4-neighbour edge steeper than ``talus`` (rise/run)."""
    z = z.copy()
    limit = talus * resolution_m
    for _ in range(iterations):
        flux = np.zeros_like(z)
        for axis in (0, 1):
            diff = np.diff(z, axis=axis)  # z[k+1] - z[k]
            move = 0.25 * np.sign(diff) * np.maximum(np.abs(diff) - limit, 0.0)
            lo = [slice(None), slice(None)]
            hi = [slice(None), slice(None)]
            lo[axis], hi[axis] = slice(None, -1), slice(1, None)
            flux[tuple(lo)] += move
            flux[tuple(hi)] -= move
        z += flux
    return z


def _check(seed: int, size_m: float, relief_m: float, resolution_m: float, feature_m: float) -> int:
    """Validate the arguments; return the node count along each axis."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise TerrainError(f"seed must be a non-negative integer, got {seed!r}")
    for name, value in (("size_m", size_m), ("relief_m", relief_m), ("resolution_m", resolution_m),
                        ("feature_m", feature_m)):
        if not (np.isfinite(value) and value > 0):
            raise TerrainError(f"{name} must be a positive number, got {value}")
    n = int(round(size_m / resolution_m)) + 1
    if n < 2:
        raise TerrainError(f"size_m {size_m} is smaller than one cell of {resolution_m} m")
    if n * n > MAX_CELLS:
        raise TerrainError(
            f"size_m {size_m} at resolution_m {resolution_m} makes {n}x{n} = {n * n:,} cells, "
            f"over the limit of {MAX_CELLS:,}"
        )
    return n


def generate_terrain(
    seed: int = DEFAULT_SEED,
    size_m: float = DEFAULT_SIZE_M,
    relief_m: float = DEFAULT_RELIEF_M,
    resolution_m: float = 1.0,
    feature_m: float = FEATURE_M,
) -> ElevationMap:
    """A square, seeded terrain ``size_m`` across with ``relief_m`` from its lowest to highest node
    and hills up to ``feature_m`` long (the default: the paper's scale)."""
    n = _check(seed, size_m, relief_m, resolution_m, feature_m)
    coords = np.arange(n, dtype=np.float64) * resolution_m
    x, y = np.meshgrid(coords, coords)
    octaves = _octaves(feature_m, resolution_m)
    warp_m = 0.18 * feature_m
    wx = x + warp_m * fbm(x, y, seed + 1, feature_m, 3)
    wy = y + warp_m * fbm(x, y, seed + 2, feature_m, 3)
    crests = ridged(wx, wy, seed, feature_m, octaves)
    foothills = fbm(wx, wy, seed + 3, 1.5 * feature_m, octaves)
    z = 0.7 * crests / 2.0 + 0.3 * (foothills + 1.0)
    z = (z - z.min()) / max(float(np.ptp(z)), 1e-12)
    z = z**1.8 * (NOMINAL_RANGE_M * feature_m / FEATURE_M)  # the hill range erosion's talus test sees
    z = thermal_erosion(z, resolution_m)
    z = (z - z.min()) / max(float(np.ptp(z)), 1e-12) * relief_m
    z = np.round(z / QUANTUM_M) * QUANTUM_M
    return ElevationMap(z.astype(np.float32), resolution_m)
