"""Reading a DEM source into a map: its CRS kept or projected, cropped by windowed reads, nodata filled.

A source is a GeoTIFF (any CRS, or none), an ``.npz`` (noe's own, or matplotlib's sample form of
``elevation`` with ``xmin/xmax/ymin/ymax`` edges in degrees) or an ``.npy`` (heights only). Each is
opened as a :class:`Raster`: rows as stored, the affine transform of its pixel *edges*, its CRS; only
the window a ``bbox`` asks for is read, so a 3601 x 3601 SRTM tile or a large Cloud Optimized GeoTIFF
is never read whole.

Registration: noe's grid is node-registered, and a source's *pixel centres* become the nodes. A
projected source keeps its CRS and its pixels (the origin is its south-west pixel centre); a source
in degrees, or one the caller asks to move to another CRS, is warped by rasterio (GDAL) onto a
square grid whose south-west node is the south-west corner of the source's pixel-centre footprint
in the target CRS. That footprint's envelope includes slivers the source does not cover (a
lon/lat rectangle is a slightly rotated quadrilateral in UTM); they, and nodata holes, take the
height of the nearest valid node and are counted in ``GeoReference.nodata_filled``.

Resampling never shows a planner a hill lower than the source has it. The source's pixels are the
only heights known; after the warp (bilinear onto a grid as fine as the source's or finer, the
area average onto a coarser one), every pixel centre the map's bilinear surface passes under
lifts the four nodes around it by what it misses (:func:`cover`), so the map's surface is at or
above the source at every one of its pixels, summits included. Only what interpolation misses is
added: valleys come out no deeper than the source has them (bilinear never undershoots; a cubic
kernel would) and hills a few metres fuller, both on the safe side for a clearance above the
terrain. A window over the cell limit is read pooled to the highest pixel of each block.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from .elevation_map import MAX_CELLS, ElevationMap, TerrainError, bilinear
from .geo import UNKNOWN_DATUM, WGS84, GeoError, GeoReference, parse_crs, utm_crs, vertical_datum_of

BboxCrs = Literal["lonlat", "source"]
Bbox = tuple[float, float, float, float]

COARSER = 1.01
"""An output spacing more than this many times the source's makes a coarser grid, warped by area
average (the default spacing, rounded to a centimetre, stays bilinear)."""
STRIP_CELLS = 16_000_000
"""Source cells read at a time when a window over the cell limit is pooled down (64 MB of float32)."""
CHUNK_SAMPLES = 1_000_000
"""Source pixels placed and checked at a time when a map is lifted over them (8 MB per float64 array)."""


@dataclass(frozen=True)
class Raster:
    """A DEM as its file holds it, read lazily by window."""

    height: int
    width: int
    transform: Any
    """rasterio ``Affine`` of the pixel edges: (col, row) -> the source CRS's (x, y)."""
    crs: str | None
    """The source CRS as WKT, None when the file has none (a local metric grid)."""
    read: Callable[[Any], np.ndarray]
    """``read(window)``: float32 heights of a window, NaN where the source has none."""
    vertical_datum: str | None = None
    """What the file says the heights are above, if it says."""
    nodata_filled: int = 0
    """Nodes an earlier import already filled (noe's own files), carried only when the whole file is read."""
    bare: bool = False
    """An image with no georeferencing at all: row 0 is the top (north), whatever the transform says."""


@contextmanager
def open_raster(path: Path, suffix: str, source_resolution_m: float) -> Iterator[Raster]:
    """The source behind ``path``; ``source_resolution_m`` is the spacing of an ``.npy`` (it stores none)."""
    if suffix in (".tif", ".tiff"):
        with _open_geotiff(path) as raster:
            yield raster
        return
    try:
        data = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise TerrainError(f"{path}: not a readable {suffix} file ({exc})") from exc
    if suffix == ".npy":
        yield _array_raster(path, data, source_resolution_m)
        return
    with data:
        yield _npz_raster(path, {k: data[k] for k in data.files})


@contextmanager
def _open_geotiff(path: Path) -> Iterator[Raster]:
    import rasterio
    from rasterio.errors import NotGeoreferencedWarning, RasterioError

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            src = rasterio.open(path)
    except RasterioError as exc:
        raise TerrainError(f"{path}: not a readable GeoTIFF ({exc})") from exc

    def read(window: Any) -> np.ndarray:
        try:
            band = src.read(1, window=window, masked=True)
        except RasterioError as exc:
            raise TerrainError(f"{path}: not a readable GeoTIFF ({exc})") from exc
        return np.ma.filled(band.astype(np.float32), np.nan)

    with src:
        tags = src.tags()
        crs = src.crs.to_wkt() if src.crs is not None else None
        datum = tags.get("NOE_VERTICAL_DATUM") or (vertical_datum_of(crs) if crs else None)
        yield Raster(src.height, src.width, src.transform, crs, read, datum,
                     int(tags.get("NOE_NODATA_FILLED", 0)), bare=crs is None and src.transform.is_identity)


def _array_raster(path: Path, z: np.ndarray, resolution_m: float, geo: GeoReference | None = None) -> Raster:
    """Heights stored south to north at ``resolution_m`` (noe's order), as a north-up raster."""
    from rasterio.transform import from_origin

    z = _numeric_grid(path, z)
    ny = z.shape[0]
    k = 1.0 if geo is None else geo.metres_per_unit
    x0, y0 = (0.0, 0.0) if geo is None else geo.origin
    r = resolution_m / k
    transform = from_origin(x0 - 0.5 * r, y0 + (ny - 0.5) * r, r, r)
    crs = None if geo is None else geo.crs_wkt
    datum = None if geo is None else geo.vertical_datum
    filled = 0 if geo is None else geo.nodata_filled
    return _memory_raster(z[::-1], transform, crs, datum, filled)


def _npz_raster(path: Path, fields: dict[str, np.ndarray]) -> Raster:
    if "elevations" in fields:
        resolution_m = float(fields["resolution_m"]) if "resolution_m" in fields else 1.0
        geo = None
        if "crs_wkt" in fields:
            geo = GeoReference(str(fields["crs_wkt"]), tuple(np.asarray(fields["origin"], dtype=np.float64)),
                               str(fields["vertical_datum"]), int(fields["nodata_filled"]))
        return _array_raster(path, fields["elevations"], resolution_m, geo)
    if "elevation" in fields and all(k in fields for k in ("xmin", "xmax", "ymin", "ymax")):
        return _edges_raster(path, fields)
    raise TerrainError(f"{path}: .npz has no 'elevations' array (keys: {', '.join(fields)})")


def _edges_raster(path: Path, f: dict[str, np.ndarray]) -> Raster:
    """matplotlib's sample form: ``elevation`` drawn north up (row 0 on the northern edge) and its edges.

    Whichever of ``ymin``/``ymax`` is larger is the northern edge (the Jacksboro sample names it
    ``ymin``); when ``dx``/``dy`` times the pixel count spans the edges, they are pixel edges, when
    one pixel less does, pixel centres. Edges within +-180 / +-90 are degrees (WGS84), else metres.
    """
    from rasterio.transform import from_origin

    z = _numeric_grid(path, f["elevation"])
    ny, nx = z.shape
    xs, ys = sorted((float(f["xmin"]), float(f["xmax"]))), sorted((float(f["ymin"]), float(f["ymax"])))
    spans = xs[1] - xs[0], ys[1] - ys[0]
    steps = []
    for span, n, key in ((spans[0], nx, "dx"), (spans[1], ny, "dy")):
        d = float(f[key]) if key in f else span / n
        if not (math.isfinite(d) and d > 0 and span > 0):
            raise TerrainError(f"{path}: edges {key[1]}min/{key[1]}max and {key} do not describe a grid")
        centres = math.isclose((n - 1) * d, span, rel_tol=1e-3) and not math.isclose(n * d, span, rel_tol=1e-3)
        steps.append((d, 0.5 * d if centres else 0.0))
    (dx, padx), (dy, pady) = steps
    degrees = -180.0 <= xs[0] <= xs[1] <= 180.0 and -90.0 <= ys[0] <= ys[1] <= 90.0
    crs = _wkt(WGS84) if degrees else None
    return _memory_raster(z, from_origin(xs[0] - padx, ys[1] + pady, dx, dy), crs, None, 0)


def _wkt(text: str) -> str:
    from pyproj import CRS

    return str(CRS.from_user_input(text).to_wkt())


def _numeric_grid(path: Path, z: np.ndarray) -> np.ndarray:
    if z.ndim != 2 or not np.issubdtype(z.dtype, np.number):
        raise TerrainError(f"{path}: expected a 2D numeric array, got {z.dtype} of shape {z.shape}")
    z = z.astype(np.float32)
    if not np.isfinite(z).all():
        raise TerrainError(f"{path}: elevations contain NaN or infinite values")
    return z


def _memory_raster(z: np.ndarray, transform: Any, crs: str | None, datum: str | None, filled: int) -> Raster:
    def read(window: Any) -> np.ndarray:
        rows, cols = window.toslices()
        return z[rows, cols]

    return Raster(z.shape[0], z.shape[1], transform, crs, read, datum, filled)


def bbox_window(src: Raster, bbox: Bbox, bbox_crs: BboxCrs) -> Any:
    """The pixel window covering ``bbox`` (W, S, E, N), rounded outwards and clipped to the raster."""
    from rasterio.errors import WindowError
    from rasterio.warp import transform_bounds
    from rasterio.windows import Window, from_bounds

    w, s, e, n = bbox
    if not all(math.isfinite(v) for v in bbox) or not (w < e and s < n):
        raise GeoError(f"bbox must be W,S,E,N with W < E and S < N, got {','.join(f'{v:g}' for v in bbox)}")
    if bbox_crs == "lonlat":
        if src.crs is None:
            raise GeoError("the DEM has no CRS, so a bbox in lon/lat cannot be placed on it: use --bbox-crs source")
        if not (-180 <= w and e <= 180 and -90 <= s and n <= 90):
            raise GeoError(f"bbox {w:g},{s:g},{e:g},{n:g} is not in degrees (lon within +-180, lat within +-90)")
        w, s, e, n = transform_bounds(WGS84, src.crs, w, s, e, n, densify_pts=21)
    win = from_bounds(w, s, e, n, transform=src.transform)
    c0, r0 = math.floor(win.col_off), math.floor(win.row_off)
    c1, r1 = math.ceil(win.col_off + win.width), math.ceil(win.row_off + win.height)
    full = Window(0, 0, src.width, src.height)
    try:
        clipped = Window(c0, r0, c1 - c0, r1 - r0).intersection(full)
    except WindowError:
        clipped = None
    if clipped is None or clipped.width < 2 or clipped.height < 2:
        raise GeoError(f"bbox {','.join(f'{v:g}' for v in bbox)} ({bbox_crs}) lies outside the raster "
                       f"(or covers less than 2 x 2 of its pixels); the raster spans {_extent(src, bbox_crs)}")
    return clipped


def _extent(src: Raster, bbox_crs: BboxCrs) -> str:
    """The raster's bounds as W,S,E,N in the bbox's terms, for an error message."""
    from rasterio.transform import array_bounds
    from rasterio.warp import transform_bounds

    w, s, e, n = array_bounds(src.height, src.width, src.transform)
    w, s, e, n = min(w, e), min(s, n), max(w, e), max(s, n)
    if bbox_crs == "lonlat" and src.crs is not None:
        w, s, e, n = transform_bounds(src.crs, WGS84, w, s, e, n, densify_pts=21)
        return f"{w:.5f},{s:.5f},{e:.5f},{n:.5f} (lon/lat)"
    return f"{w:g},{s:g},{e:g},{n:g}"


def check_cells(ny: int, nx: int, what: str) -> None:
    if ny * nx > MAX_CELLS:
        raise TerrainError(f"{what} would make a {ny}x{nx} = {ny * nx:,}-cell grid, over the limit of {MAX_CELLS:,}")


def _read(src: Raster, window: Any) -> tuple[np.ndarray, Any]:
    """The window's heights and the transform of what was read. A window over the cell limit is read
    in strips and pooled f x f to its highest pixel (a planner must not see a hill lower than it
    is); the last rows and columns that do not fill a block are left out."""
    from rasterio.transform import Affine
    from rasterio.windows import Window
    from rasterio.windows import transform as window_transform

    height, width = int(window.height), int(window.width)
    t = window_transform(window, src.transform)
    if height * width <= MAX_CELLS:
        return src.read(window), t
    f = int(np.ceil(np.sqrt(height * width / MAX_CELLS)))
    ny, nx = height // f, width // f
    if ny < 2 or nx < 2:
        raise TerrainError(f"a {height} x {width} window cannot be pooled to fit {MAX_CELLS:,} cells")
    z = np.empty((ny, nx), dtype=np.float32)
    rows = max(1, STRIP_CELLS // (nx * f * f)) * f  # source rows per strip, whole blocks
    for r in range(0, ny * f, rows):
        n = min(rows, ny * f - r)
        strip = src.read(Window(window.col_off, window.row_off + r, nx * f, n)).reshape(n // f, f, nx, f)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # an all-nodata block stays NaN
            z[r // f : (r + n) // f] = np.nanmax(strip, axis=(1, 3))
    return z, t @ Affine.scale(f, f)


def read_kept(src: Raster, window: Any, vertical_datum: str | None) -> ElevationMap:
    """The window on the source's own grid and CRS: pixel centres as nodes, the SW one at the origin."""
    z, t = _read(src, window)
    if abs(t.b) > 1e-12 or abs(t.d) > 1e-12:
        raise TerrainError(f"rotated rasters are not supported (transform {tuple(t)[:6]})")
    k = 1.0 if src.crs is None else float(parse_crs(src.crs).axis_info[0].unit_conversion_factor)
    north_up = t.e < 0 or src.bare
    if north_up:
        z = z[::-1]
    if t.a < 0:
        z = z[:, ::-1]
    ny, nx = z.shape
    # the south-west pixel centre, in the source CRS
    origin = t @ (0.5 if t.a > 0 else nx - 0.5, ny - 0.5 if north_up else 0.5)
    z, filled = _filled(z)
    z, res = square_pixels(z, abs(t.a) * k, abs(t.e) * k)
    if src.crs is None:
        return ElevationMap(z, res)
    datum = vertical_datum or src.vertical_datum or UNKNOWN_DATUM
    return ElevationMap(z, res, GeoReference(src.crs, origin, datum, _earlier(src, window) + filled))


def read_projected(src: Raster, window: Any, target: str | None, resolution_m: float | None,
                   vertical_datum: str | None) -> ElevationMap:
    """The window warped onto a square grid in ``target`` (default: the UTM zone of its centre)."""
    from rasterio.transform import from_origin
    from rasterio.warp import Resampling, reproject, transform_bounds

    assert src.crs is not None
    z, t = _read(src, window)
    rows, cols = z.shape
    xs, ys = t @ (np.array([0.5, cols - 0.5]), np.array([0.5, rows - 0.5]))  # outer pixel centres
    centres = (min(xs), min(ys), max(xs), max(ys))
    lonlat = transform_bounds(src.crs, WGS84, *centres, densify_pts=21)
    dst = parse_crs(target) if target is not None else utm_crs(*lonlat)
    dst_wkt = dst.to_wkt()
    left, bottom, right, top = transform_bounds(src.crs, dst_wkt, *centres, densify_pts=21)
    k = float(dst.axis_info[0].unit_conversion_factor)
    spacing = source_spacing_m(src.crs, t, lonlat)
    if resolution_m is None:  # the source's finer spacing, coarsened only to fit the cell limit
        area = (right - left) * (top - bottom) * k * k
        resolution_m = max(round(spacing, 2), 1.01 * math.sqrt(area / MAX_CELLS))
    r = resolution_m / k
    # enough nodes to cover the footprint: the last row and column may lie up to a spacing beyond it
    nx, ny = int(math.ceil((right - left) / r - 1e-9)) + 1, int(math.ceil((top - bottom) / r - 1e-9)) + 1
    check_cells(ny, nx, f"projecting at resolution_m {resolution_m:g}")
    if nx < 2 or ny < 2:
        raise TerrainError(f"resolution_m {resolution_m:g} is coarser than the area ({(right - left) * k:.1f} m east)")
    out = np.full((ny, nx), np.nan, dtype=np.float32)
    dst_t = from_origin(left - 0.5 * r, bottom + (ny - 0.5) * r, r, r)
    resampling = Resampling.average if resolution_m > COARSER * spacing else Resampling.bilinear
    reproject(source=z, destination=out, src_transform=t, src_crs=src.crs, src_nodata=np.nan, dst_transform=dst_t,
              dst_crs=dst_wkt, dst_nodata=np.nan, resampling=resampling)
    grid, filled = _filled(out[::-1])
    _cover_warped(grid, resolution_m, z, t, src.crs, dst_wkt, (left, bottom), k)
    datum = vertical_datum or src.vertical_datum or UNKNOWN_DATUM
    geo = GeoReference(dst_wkt, (left, bottom), datum, _earlier(src, window) + filled)
    return ElevationMap(grid, resolution_m, geo)


def source_spacing_m(crs_wkt: str, t: Any, lonlat: Bbox) -> float:
    """The finer of a source's two pixel spacings in metres (geodesic at its centre when in degrees)."""
    from pyproj import CRS, Geod

    crs = CRS.from_user_input(crs_wkt)
    if not crs.is_geographic:
        return min(abs(t.a), abs(t.e)) * float(crs.axis_info[0].unit_conversion_factor)
    lon, lat = 0.5 * (lonlat[0] + lonlat[2]), 0.5 * (lonlat[1] + lonlat[3])
    geod = Geod(ellps="WGS84")
    east = geod.inv(lon, lat, lon + abs(t.a), lat)[2]
    north = geod.inv(lon, lat, lon, lat + abs(t.e))[2]
    return float(min(east, north))


def _earlier(src: Raster, window: Any) -> int:
    """The fill count a noe file recorded, when the whole file is read; a crop cannot tell which of
    those nodes it holds, so it counts only what it fills itself."""
    whole = (window.col_off, window.row_off, window.width, window.height) == (0, 0, src.width, src.height)
    return src.nodata_filled if whole else 0


def _filled(z: np.ndarray) -> tuple[np.ndarray, int]:
    """``z`` with its NaN nodes filled from the nearest valid node, and how many there were."""
    valid = np.isfinite(z)
    return fill_nodata(np.ascontiguousarray(z), valid, "the DEM (the part read)"), int(valid.size - valid.sum())


def fill_nodata(z: np.ndarray, valid: np.ndarray, source: str = "raster") -> np.ndarray:
    """Give every invalid cell the height of its nearest valid cell; refuse a raster with none."""
    if not valid.any():
        raise TerrainError(f"{source} has no valid cells (all nodata or NaN)")
    if valid.all():
        return z
    from scipy.ndimage import distance_transform_edt

    _, (ii, jj) = distance_transform_edt(~valid, return_indices=True)
    return z[ii, jj]


def square_pixels(z: np.ndarray, dx: float, dy: float) -> tuple[np.ndarray, float]:
    """Resample a grid of dx x dy pixels to square pixels of min(dx, dy), bilinearly, keeping the SW node."""
    if np.isclose(dx, dy, rtol=1e-6):
        return z, dx
    res = min(dx, dy)
    ny, nx = z.shape
    nx2 = int(round((nx - 1) * dx / res)) + 1
    ny2 = int(round((ny - 1) * dy / res)) + 1
    check_cells(ny2, nx2, "square-pixel resampling")
    u, v = np.meshgrid(np.arange(nx2) * res / dx, np.arange(ny2) * res / dy)
    out = np.asarray(bilinear(z, 1.0, u, v), dtype=np.float32)

    def samples() -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        for rows in _row_chunks(z):
            i, j = np.meshgrid(rows, np.arange(nx), indexing="ij")
            yield j.ravel() * dx, i.ravel() * dy, z[rows].ravel()

    cover(out, res, samples())
    return out, res


def _row_chunks(z: np.ndarray) -> Iterator[np.ndarray]:
    """Row indices of ``z`` in chunks of about :data:`CHUNK_SAMPLES` pixels."""
    step = max(1, CHUNK_SAMPLES // z.shape[1])
    for r in range(0, z.shape[0], step):
        yield np.arange(r, min(r + step, z.shape[0]))


def cover(grid: np.ndarray, resolution_m: float, samples: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> None:
    """Lift nodes of ``grid`` (node-registered, row 0 south) in place so that its bilinear surface is
    at or above every sample: ``samples`` yields arrays ``(x, y, height)`` in map metres (in chunks,
    to bound memory). A sample the surface misses by d lifts the four nodes around it to at least
    their height plus d; their weights sum to one, so the surface there rises by at least d, and
    other samples only lift it further. Nothing is lowered; NaN samples are skipped."""
    ny, nx = grid.shape
    lifted = grid.astype(np.float64).reshape(-1)
    for x, y, heights in samples:
        u = np.clip(np.asarray(x, dtype=np.float64) / resolution_m, 0.0, nx - 1)
        v = np.clip(np.asarray(y, dtype=np.float64) / resolution_m, 0.0, ny - 1)
        j0, i0 = np.minimum(u.astype(np.intp), nx - 2), np.minimum(v.astype(np.intp), ny - 2)
        fu, fv = u - j0, v - i0
        k = i0 * nx + j0  # the south-west node of each sample's cell
        corners = ((k, (1 - fu) * (1 - fv)), (k + 1, fu * (1 - fv)), (k + nx, (1 - fu) * fv), (k + nx + 1, fu * fv))
        surface = sum(grid.flat[n].astype(np.float64) * w for n, w in corners)
        miss = np.asarray(heights, dtype=np.float64) - surface
        short = miss > 0
        for n, _ in corners:
            np.maximum.at(lifted, n[short], grid.flat[n[short]] + miss[short])
    up = lifted.astype(np.float32).reshape(grid.shape)
    np.nextafter(up, np.float32(np.inf), out=up, where=up < lifted.reshape(grid.shape))  # round up, never down
    grid[...] = up


def _cover_warped(grid: np.ndarray, resolution_m: float, z: np.ndarray, t: Any, src_crs: str, dst_crs: str,
                  origin: tuple[float, float], k: float) -> None:
    """:func:`cover` with every pixel centre of a warped source (``t``, ``src_crs``), placed on the
    map (``dst_crs``, its south-west node at ``origin``, ``k`` metres per unit)."""
    from pyproj import CRS, Transformer

    to_dst = Transformer.from_crs(CRS.from_user_input(src_crs), CRS.from_user_input(dst_crs), always_xy=True)

    def samples() -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        for rows in _row_chunks(z):
            r, c = np.meshgrid(rows + 0.5, np.arange(z.shape[1]) + 0.5, indexing="ij")
            wx, wy = to_dst.transform(*(t @ (c.ravel(), r.ravel())))
            yield (np.asarray(wx) - origin[0]) * k, (np.asarray(wy) - origin[1]) * k, z[rows].ravel()

    cover(grid, resolution_m, samples())
