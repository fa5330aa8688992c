"""Terrain files through rasterio and numpy: registration, CRS units, nodata, rescaling, atomic writes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rasterio
from rasterio.crs import CRS
from rasterio.transform import Affine

from terrains import ElevationMap, NoeError, generate_terrain, load_terrain, rescale_terrain, save_terrain


def write_dem(path: Path, z_north_up: np.ndarray, transform: Affine, crs: str | None, nodata: float | None = None) -> None:
    """A GeoTIFF as a real DEM comes: rows north to south, a CRS, perhaps a nodata value."""
    with rasterio.open(
        path, "w", driver="GTiff", width=z_north_up.shape[1], height=z_north_up.shape[0], count=1,
        dtype="float32", transform=transform, crs=CRS.from_string(crs) if crs else None, nodata=nodata,
    ) as dst:
        dst.write(z_north_up.astype(np.float32), 1)


@pytest.mark.parametrize("suffix", [".tif", ".npz"])
def test_round_trip_exact(tmp_path: Path, suffix: str) -> None:
    emap = generate_terrain(seed=3, size_m=60.0, resolution_m=0.5)
    path = save_terrain(emap, tmp_path / f"t{suffix}")
    back = load_terrain(path)
    assert back.resolution_m == 0.5
    assert back.elevations.tobytes() == emap.elevations.tobytes()


def test_npy_takes_the_resolution_from_the_caller(tmp_path: Path) -> None:
    emap = generate_terrain(seed=3, size_m=40.0, resolution_m=2.0)
    back = load_terrain(save_terrain(emap, tmp_path / "t.npy"), resolution_m=2.0)
    assert back.size_m == (40.0, 40.0) and back.elevations.tobytes() == emap.elevations.tobytes()


def test_geotiff_pixel_centres_are_the_nodes(tmp_path: Path) -> None:
    z = np.arange(12, dtype=np.float32).reshape(3, 4)  # row 0 is south
    save_terrain(ElevationMap(z, 2.0), tmp_path / "t.tif")
    with rasterio.open(tmp_path / "t.tif") as src:
        assert src.xy(2, 0) == (0.0, 0.0)  # the south-west pixel centre is the origin node
        assert src.xy(0, 3) == (6.0, 4.0)  # the north-east one is the far node
        assert src.read(1)[2, 0] == z[0, 0] and src.read(1)[0, 3] == z[2, 3]
        assert src.bounds == (-1.0, -1.0, 7.0, 5.0)


def test_geographic_dem_with_nodata(tmp_path: Path) -> None:
    # 1 arc-second pixels at 45 deg N: about 21.9 m east and 30.7 m north; a nodata hole
    z = np.add.outer(np.arange(20.0), np.arange(30.0)).astype(np.float32)
    z[5:8, 10:12] = -9999.0
    sec = 1.0 / 3600.0
    write_dem(tmp_path / "geo.tif", z, Affine(sec, 0, 7.0, 0, -sec, 45.0 + 10 * sec), "EPSG:4326", nodata=-9999.0)
    emap = load_terrain(tmp_path / "geo.tif")
    dx = sec * 111_320.0 * np.cos(np.radians(45.0))
    assert emap.resolution_m == pytest.approx(dx, rel=1e-3)  # resampled to the finer (east) spacing
    assert emap.size_m[0] == pytest.approx(29 * dx, rel=1e-3)
    assert emap.size_m[1] == pytest.approx(19 * sec * 110_574.0, rel=0.02)
    assert emap.z_min == 0.0 and emap.z_max == pytest.approx(48.0)  # the hole was filled from neighbours
    # the raster's north-west corner (row 0, col 0) is z = 0: after the flip it is the north edge
    assert emap.elevations[-1, 0] == pytest.approx(0.0) and emap.elevations[0, 0] == pytest.approx(19.0)


def test_projected_dem_in_feet(tmp_path: Path) -> None:
    z = np.random.default_rng(0).uniform(0, 50, (8, 10))
    write_dem(tmp_path / "ft.tif", z, Affine(10.0, 0, 6e6, 0, -10.0, 2e6), "EPSG:2227")  # US survey feet
    emap = load_terrain(tmp_path / "ft.tif")
    assert emap.resolution_m == pytest.approx(3.048006, rel=1e-5)
    assert emap.shape == (8, 10)
    np.testing.assert_allclose(emap.elevations, z[::-1], rtol=1e-6)


def test_south_up_raster_needs_no_flip(tmp_path: Path) -> None:
    z = np.arange(12, dtype=np.float32).reshape(3, 4)
    write_dem(tmp_path / "s.tif", z, Affine(1.0, 0, 100.0, 0, 1.0, 200.0), None)
    np.testing.assert_array_equal(load_terrain(tmp_path / "s.tif").elevations, z)


@pytest.mark.filterwarnings("ignore::rasterio.errors.NotGeoreferencedWarning")
def test_bare_image_reads_as_north_up(tmp_path: Path) -> None:
    z = np.arange(12, dtype=np.float32).reshape(3, 4)
    with rasterio.open(tmp_path / "bare.tif", "w", driver="GTiff", width=4, height=3, count=1, dtype="float32") as dst:
        dst.write(z, 1)
    emap = load_terrain(tmp_path / "bare.tif")
    assert emap.resolution_m == 1.0
    np.testing.assert_array_equal(emap.elevations, z[::-1])


def test_dem_over_the_cell_limit_is_read_averaged_down(tmp_path: Path, monkeypatch) -> None:
    import terrains.io

    z = np.add.outer(np.arange(40.0), np.arange(60.0))
    write_dem(tmp_path / "big.tif", z, Affine(1.0, 0, 0, 0, -1.0, 40.0), "EPSG:32633")
    monkeypatch.setattr(terrains.io, "MAX_CELLS", 600)  # a 2400-cell raster is 'too big' here
    emap = load_terrain(tmp_path / "big.tif")
    assert emap.shape == (20, 30) and emap.resolution_m == 2.0
    assert emap.z_max - emap.z_min == pytest.approx(96.0, abs=2.0)


def test_rescale_to_extent_relief_and_resolution(small_terrain) -> None:
    out = rescale_terrain(small_terrain, size_m=60.0, relief_m=10.0, resolution_m=0.5)
    assert out.size_m == (60.0, 60.0) and out.resolution_m == 0.5
    assert out.z_min == pytest.approx(0.0) and out.z_max == pytest.approx(10.0, rel=1e-5)
    # same place in relative coordinates, same relative height
    rel = (small_terrain.elevation(90.0, 84.0) - small_terrain.z_min) / (small_terrain.z_max - small_terrain.z_min)
    assert out.elevation(45.0, 42.0) / 10.0 == pytest.approx(rel, abs=0.01)
    same = rescale_terrain(small_terrain)
    assert same.elevations.tobytes() == small_terrain.elevations.tobytes()


def test_rescale_non_square_keeps_aspect_and_smooths_when_shrinking() -> None:
    rng = np.random.default_rng(0)
    emap = ElevationMap(rng.uniform(0, 1, (101, 201)).astype(np.float32), 1.0)
    small = rescale_terrain(emap, size_m=100.0, resolution_m=5.0)
    assert small.size_m == (100.0, 50.0) and small.shape == (11, 21)
    assert small.elevations.std() < 0.5 * emap.elevations.std()  # white noise averaged, not aliased


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"size_m": -1.0}, "size_m"), ({"resolution_m": 0.001}, "over the limit"), ({"resolution_m": 500.0}, "coarser")],
)
def test_rescale_bad_arguments(small_terrain, kwargs: dict, match: str) -> None:
    with pytest.raises(NoeError, match=match):
        rescale_terrain(small_terrain, **kwargs)


def test_rescale_flat_terrain_to_relief(flat_terrain) -> None:
    with pytest.raises(NoeError, match="flat"):
        rescale_terrain(flat_terrain, relief_m=60.0)


def test_bad_files(tmp_path: Path) -> None:
    with pytest.raises(NoeError, match="no such"):
        load_terrain(tmp_path / "missing.tif")
    (tmp_path / "junk.tif").write_text("not a tiff")
    with pytest.raises(NoeError, match="not a readable GeoTIFF"):
        load_terrain(tmp_path / "junk.tif")
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(NoeError, match="not a readable"):
        load_terrain(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", heights=np.zeros((3, 3)))
    with pytest.raises(NoeError, match="no 'elevations'"):
        load_terrain(tmp_path / "other.npz")
    np.save(tmp_path / "nan.npy", np.array([[0.0, np.nan], [1.0, 2.0]]))
    with pytest.raises(NoeError, match="NaN"):
        load_terrain(tmp_path / "nan.npy")
    write_dem(tmp_path / "empty.tif", np.full((4, 4), -1.0), Affine(1, 0, 0, 0, -1, 4), None, nodata=-1.0)
    with pytest.raises(NoeError, match="no valid cells"):
        load_terrain(tmp_path / "empty.tif")
    with pytest.raises(NoeError, match="unknown terrain file type"):
        save_terrain(ElevationMap(np.zeros((2, 2)), 1.0), tmp_path / "t.csv")


def test_failed_write_leaves_nothing(tmp_path: Path) -> None:
    (tmp_path / "t.tif").mkdir()  # the target name is taken by a directory: the rename fails
    with pytest.raises(OSError):
        save_terrain(ElevationMap(np.zeros((2, 2)), 1.0), tmp_path / "t.tif")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.tif"]
    assert not any((tmp_path / "t.tif").iterdir())
