"""Terrain files: GeoTIFF (rasterio), ``.npy`` and ``.npz``; import of real DEMs; the default terrain.

Registration: our grid is node-registered (``elevations[i, j]`` at ``x = j * res``,
``y = i * res``), so a GeoTIFF we write has its *pixel centres* on the nodes: the transform's
origin is half a pixel west and north of the north-west node, and rows run north to south as
GeoTIFF expects. A geo-referenced map is written in its CRS (the transform places the south-west
node at ``GeoReference.origin``) with its vertical datum and nodata count as tags; one without is
written in the local metric frame. ``.npy`` holds heights only (rows south to north, resolution
given by the caller); ``.npz`` holds ``elevations`` and ``resolution_m``, and ``crs_wkt``,
``origin``, ``vertical_datum`` and ``nodata_filled`` when geo-referenced. Reading any DEM, ours or
not, is :mod:`terrains.dem`'s.

Every write goes to a temporary name in the target directory and is renamed into place, so a
failure never leaves a half-written file.
"""

from __future__ import annotations

import hashlib
import os
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from .atomic import atomic_path
from .dem import Bbox, BboxCrs, Raster, bbox_window, check_cells, open_raster, read_kept, read_projected
from .elevation_map import ElevationMap, TerrainError, bilinear
from .geo import parse_crs

SUFFIXES = (".tif", ".tiff", ".npy", ".npz")
"""File types noe reads and writes."""
DEFAULT_TERRAIN_PATH = Path(__file__).parent / "data" / "default.npz"
"""The embedded default terrain: ``generate_terrain()`` at ``DEFAULT_SEED``."""


def terrain_id(emap: ElevationMap) -> str:
    """Short sha256 of the grid and its resolution: names a terrain in datasets and checkpoints."""
    h = hashlib.sha256()
    h.update(np.asarray(emap.shape, dtype=np.int64).tobytes())
    h.update(np.float64(emap.resolution_m).tobytes())
    h.update(emap.elevations.tobytes())
    return h.hexdigest()[:16]


def terrain_suffix(path: Path) -> str:
    """The lower-case suffix of a terrain file name; refuses types noe cannot read or write."""
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise TerrainError(f"{path}: unknown terrain file type {suffix or '(none)'!r}; use one of {', '.join(SUFFIXES)}")
    return suffix


def load_terrain(path: str | os.PathLike, resolution_m: float = 1.0) -> ElevationMap:
    """Read a terrain file (or any DEM :func:`import_dem` reads, with its defaults); ``resolution_m``
    applies only to ``.npy`` (which stores none)."""
    return import_dem(path, source_resolution_m=resolution_m)


def import_dem(
    path: str | os.PathLike,
    *,
    crs: str | None = None,
    bbox: Bbox | None = None,
    bbox_crs: BboxCrs = "lonlat",
    resolution_m: float | None = None,
    vertical_datum: str | None = None,
    source_resolution_m: float = 1.0,
) -> ElevationMap:
    """A DEM at its true size: a projected source keeps its CRS and grid, a source in degrees is
    projected to its UTM zone, ``crs`` (``EPSG:N``, WKT) moves it to that CRS.

    ``bbox`` (W, S, E, N; in lon/lat, or in the source CRS with ``bbox_crs="source"``) crops with a
    windowed read; ``resolution_m`` is the output grid spacing (default: the source's, in metres);
    ``vertical_datum`` names what the heights are above when the file does not say (or says wrong).
    """
    path = Path(path)
    suffix = terrain_suffix(path)
    if not path.is_file():
        raise TerrainError(f"{path}: no such terrain file")
    if resolution_m is not None and not (np.isfinite(resolution_m) and resolution_m > 0):
        raise TerrainError(f"resolution_m must be a positive number, got {resolution_m}")
    target = None if crs is None else parse_crs(crs).to_wkt()
    if vertical_datum is not None and not vertical_datum.strip():
        raise TerrainError("vertical_datum must be a non-empty name")
    with open_raster(path, suffix, source_resolution_m) as src:
        if target is not None and src.crs is None:
            raise TerrainError(f"{path} has no CRS to project from: --crs needs a geo-referenced source")
        window = bbox_window(src, bbox, bbox_crs) if bbox is not None else _full_window(src)
        if src.crs is not None and _is_geographic(src.crs):
            return read_projected(src, window, target, resolution_m, vertical_datum)
        if src.crs is not None and (resolution_m is not None or target is not None and not _same_crs(target, src.crs)):
            return read_projected(src, window, target or src.crs, resolution_m, vertical_datum)
        emap = read_kept(src, window, vertical_datum)
    return emap if resolution_m is None else rescale_terrain(emap, resolution_m=resolution_m)


def _full_window(src: Raster) -> Any:
    from rasterio.windows import Window

    return Window(0, 0, src.width, src.height)


def _is_geographic(crs_wkt: str) -> bool:
    from pyproj import CRS

    return bool(CRS.from_user_input(crs_wkt).is_geographic)


def _same_crs(a: str, b: str) -> bool:
    from pyproj import CRS

    return bool(CRS.from_user_input(a) == CRS.from_user_input(b))


def save_terrain(emap: ElevationMap, path: str | os.PathLike) -> Path:
    """Write ``emap`` as GeoTIFF, ``.npy`` or ``.npz`` (by suffix), atomically; returns the path.

    ``.npy`` keeps no geo-reference (it holds heights only)."""
    path = Path(path)
    suffix = terrain_suffix(path)
    with atomic_path(path) as tmp:
        if suffix in (".tif", ".tiff"):
            _write_geotiff(emap, tmp)
        else:
            with open(tmp, "wb") as fh:
                if suffix == ".npy":
                    np.save(fh, emap.elevations)
                else:
                    np.savez_compressed(fh, **_npz_fields(emap))
    return path


def _npz_fields(emap: ElevationMap) -> dict[str, Any]:
    fields: dict[str, Any] = {"elevations": emap.elevations, "resolution_m": np.float64(emap.resolution_m)}
    if emap.geo is not None:
        fields.update(crs_wkt=np.array(emap.geo.crs_wkt), origin=np.array(emap.geo.origin, dtype=np.float64),
                      vertical_datum=np.array(emap.geo.vertical_datum),
                      nodata_filled=np.int64(emap.geo.nodata_filled))
    return fields


def _write_geotiff(emap: ElevationMap, path: Path) -> None:
    import rasterio
    from rasterio.transform import Affine

    ny, nx = emap.shape
    geo = emap.geo
    k = 1.0 if geo is None else geo.metres_per_unit
    x0, y0 = (0.0, 0.0) if geo is None else geo.origin
    r = emap.resolution_m / k
    # Pixel centres on the nodes: the north-west corner is half a pixel beyond the NW node.
    transform = Affine(r, 0.0, x0 - 0.5 * r, 0.0, -r, y0 + (ny - 0.5) * r)
    profile = dict(driver="GTiff", width=nx, height=ny, count=1, dtype="float32", transform=transform,
                   compress="deflate", predictor=3, tiled=nx >= 256 and ny >= 256,
                   crs=None if geo is None else rasterio.crs.CRS.from_wkt(geo.crs_wkt))
    tags = {"AREA_OR_POINT": "Area"}
    if geo is None:
        tags["NOE_FRAME"] = "local metric, origin at the south-west node"
    else:
        tags.update(NOE_FRAME="map x, y = metres east and north of the south-west pixel centre",
                    NOE_VERTICAL_DATUM=geo.vertical_datum, NOE_NODATA_FILLED=str(geo.nodata_filled))
    with rasterio.open(path, "w", **profile) as dst:
        dst.write(emap.elevations[::-1], 1)
        dst.update_tags(**tags)


def rescale_terrain(
    emap: ElevationMap,
    *,
    size_m: float | None = None,
    relief_m: float | None = None,
    resolution_m: float | None = None,
) -> ElevationMap:
    """Scale a DEM so its longer side spans ``size_m`` and its heights ``[0, relief_m]``, on a new grid.

    Any argument left ``None`` keeps that property of ``emap``. Shrinking pre-smooths the grid
    (a Gaussian of half the shrink factor) so that the coarser grid does not alias. A new
    ``resolution_m`` alone keeps the geo-reference (the south-west node stays where it is); a
    rescaled size or relief drops it: the map is then a model of the place, not the place.
    """
    for name, value in (("size_m", size_m), ("relief_m", relief_m), ("resolution_m", resolution_m)):
        if value is not None and not (np.isfinite(value) and value > 0):
            raise TerrainError(f"{name} must be a positive number, got {value}")
    sx, sy = emap.size_m
    scale = 1.0 if size_m is None else size_m / max(sx, sy)
    res = emap.resolution_m if resolution_m is None else resolution_m
    nx = int(round(sx * scale / res)) + 1
    ny = int(round(sy * scale / res)) + 1
    check_cells(ny, nx, f"size_m {size_m} at resolution_m {res}")
    if nx < 2 or ny < 2:
        raise TerrainError(f"resolution_m {res} is coarser than the terrain's extent {sx * scale:.1f} m")
    z = emap.elevations.astype(np.float64)
    shrink = res / (emap.resolution_m * scale)  # source cells per target cell
    if shrink > 1.5:
        from scipy.ndimage import gaussian_filter

        z = gaussian_filter(z, sigma=0.5 * shrink, mode="nearest")
    u, v = np.meshgrid(np.arange(nx) * res / scale, np.arange(ny) * res / scale)
    z = np.asarray(bilinear(z, emap.resolution_m, u, v))
    if relief_m is not None:
        span = float(np.ptp(z))
        if span <= 0:
            raise TerrainError("the terrain is flat: it has no relief to rescale to relief_m")
        z = (z - z.min()) * (relief_m / span)
    geo = emap.geo if size_m is None and relief_m is None else None
    return ElevationMap(z.astype(np.float32), res, geo)


@lru_cache(maxsize=1)
def default_terrain() -> ElevationMap:
    """The embedded default terrain that ``noe demo`` and ``noe serve`` use (cached)."""
    return load_terrain(DEFAULT_TERRAIN_PATH)
