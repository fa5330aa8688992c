"""Resampling a DEM never shows a hill lower than the source has it: the map's surface at or above
every source pixel, on grids finer and coarser than the source's, and pooled reads over the cell limit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rasterio
from rasterio.crs import CRS
from rasterio.transform import Affine

from terrains import ElevationMap, import_dem
from terrains.dem import cover, square_pixels

SEC = 1.0 / 3600.0


def write_dem(path: Path, z_north_up: np.ndarray, transform: Affine, crs: str) -> Path:
    with rasterio.open(path, "w", driver="GTiff", width=z_north_up.shape[1], height=z_north_up.shape[0], count=1,
                       dtype="float32", transform=transform, crs=CRS.from_string(crs)) as dst:
        dst.write(z_north_up.astype(np.float32), 1)
    return path


def sharp_hills(shape: tuple[int, int] = (60, 80), seed: int = 3) -> np.ndarray:
    """Rolling ground with single-pixel spikes: the summits a smoothing resampler loses first."""
    rng = np.random.default_rng(seed)
    rows, cols = np.mgrid[0 : shape[0], 0 : shape[1]]
    z = 200.0 + 30.0 * np.sin(rows / 7.0) * np.cos(cols / 9.0)
    z[rng.integers(2, shape[0] - 2, 12), rng.integers(2, shape[1] - 2, 12)] += rng.uniform(20.0, 60.0, 12)
    return z.astype(np.float32)


@pytest.fixture(scope="module")
def degrees(tmp_path_factory) -> tuple[Path, np.ndarray, Affine]:
    """3 arc-second pixels near 45 N, 7 E (about 66 m east, 93 m north), north up."""
    z = sharp_hills()
    t = Affine(3 * SEC, 0, 7.0, 0, -3 * SEC, 45.05)
    return write_dem(tmp_path_factory.mktemp("dem") / "geo.tif", z, t, "EPSG:4326"), z, t


def surface_at_pixels(emap: ElevationMap, t: Affine, shape: tuple[int, int]) -> np.ndarray:
    """The map's surface (its bilinear ``elevation``) at every source pixel centre, rows north to south."""
    rows, cols = np.mgrid[0 : shape[0], 0 : shape[1]]
    lon, lat = t @ (cols.ravel() + 0.5, rows.ravel() + 0.5)
    return np.asarray(emap.elevation(*emap.geo.from_lonlat(lon, lat))).reshape(shape)


def test_cover_lifts_the_surface_over_each_sample_and_lowers_nothing() -> None:
    rng = np.random.default_rng(0)
    grid = rng.uniform(0.0, 10.0, (12, 15)).astype(np.float32)
    before = grid.copy()
    x, y = rng.uniform(0.0, 28.0, 300), rng.uniform(0.0, 22.0, 300)
    heights = rng.uniform(0.0, 14.0, 300)
    heights[:5] = np.nan  # no height: skipped
    cover(grid, 2.0, [(x[:100], y[:100], heights[:100]), (x[100:], y[100:], heights[100:])])
    surface = np.asarray(ElevationMap(grid, 2.0).elevation(x, y))
    assert (surface[5:] >= heights[5:]).all()  # float32 rounded up: not even a rounding below
    assert (grid >= before).all() and (grid > before).any()
    untouched = before.copy()
    cover(untouched, 2.0, [(x, y, np.zeros(300))])  # every sample already under the surface
    np.testing.assert_array_equal(untouched, before)


def test_a_grid_as_fine_as_the_source_is_nowhere_below_it(degrees) -> None:
    path, z, t = degrees
    emap = import_dem(path)
    assert (surface_at_pixels(emap, t, z.shape) >= z).all()
    assert float(z.max()) <= emap.z_max < float(z.max()) + 5.0  # the spikes kept, a little fuller at most
    assert emap.z_min >= float(z.min())  # and no valley deeper than the source's
    # what interpolation already had is untouched: the surface stays close to the source
    assert np.median(surface_at_pixels(emap, t, z.shape) - z) < 0.5


@pytest.mark.parametrize("resolution_m", [25.0, 150.0, 400.0])
def test_finer_and_coarser_grids_are_nowhere_below_it_either(degrees, resolution_m: float, monkeypatch) -> None:
    import terrains.dem

    monkeypatch.setattr(terrains.dem, "CHUNK_SAMPLES", 700)  # the 4800 pixels placed in 7 chunks
    path, z, t = degrees
    emap = import_dem(path, resolution_m=resolution_m)
    assert emap.resolution_m == resolution_m and (surface_at_pixels(emap, t, z.shape) >= z).all()
    assert emap.z_max >= float(z.max()) and emap.z_min >= float(z.min())


def test_a_projected_source_coarsened_keeps_its_crs_and_its_hills(tmp_path: Path) -> None:
    z = sharp_hills((40, 50))
    t = Affine(30.0, 0, 500_000, 0, -30.0, 4_600_000)
    path = write_dem(tmp_path / "utm.tif", z, t, "EPSG:32633")
    kept = import_dem(path)
    np.testing.assert_array_equal(kept.elevations, z[::-1])  # its own grid: nothing resampled
    coarse = import_dem(path, resolution_m=90.0)
    assert (coarse.geo.crs_wkt, coarse.geo.origin, coarse.resolution_m) == (kept.geo.crs_wkt, kept.geo.origin, 90.0)
    r, c = np.mgrid[0:40, 0:50]  # pixel (r, c) is the kept map's node (39 - r, c)
    assert (np.asarray(coarse.elevation(30.0 * c, 30.0 * (39 - r))) >= z).all()


def test_non_square_pixels_made_square_are_nowhere_below_them() -> None:
    z = sharp_hills((30, 40))
    square, res = square_pixels(z, 30.0, 40.0)
    assert res == 30.0 and square.shape == (40, 40)
    i, j = np.mgrid[0:30, 0:40]
    assert (np.asarray(ElevationMap(square, res).elevation(j * 30.0, i * 40.0)) >= z).all()


def test_over_the_cell_limit_each_block_reads_as_its_highest_pixel(tmp_path: Path, monkeypatch) -> None:
    import terrains.dem

    z = sharp_hills((41, 62))
    path = write_dem(tmp_path / "big.tif", z, Affine(10.0, 0, 500_000, 0, -10.0, 4_600_000), "EPSG:32633")
    monkeypatch.setattr(terrains.dem, "MAX_CELLS", 700)  # 2542 cells: pooled 2 x 2, the odd row and column left out
    monkeypatch.setattr(terrains.dem, "STRIP_CELLS", 300)  # several strips
    emap = import_dem(path)
    blocks = z[:40, :62].reshape(20, 2, 31, 2).max(axis=(1, 3))
    assert emap.resolution_m == 20.0
    np.testing.assert_array_equal(emap.elevations, blocks[::-1])
    assert emap.geo.origin == (500_010.0, 4_600_000 - 390.0)  # the south-west block's centre
