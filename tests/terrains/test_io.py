"""Terrain files through rasterio and numpy: registration, CRS units, nodata, rescaling, atomic writes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rasterio
from pyproj import Geod
from rasterio.crs import CRS
from rasterio.transform import Affine

from terrains import (
    ElevationMap,
    NoeError,
    generate_terrain,
    import_dem,
    load_terrain,
    rescale_terrain,
    save_terrain,
)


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


def test_geographic_dem_is_projected_to_its_utm_zone_with_nodata_filled(tmp_path: Path) -> None:
    # 1 arc-second pixels at 45 deg N, 7 deg E (UTM 32N): about 21.9 m east and 30.9 m north; a nodata hole
    z = np.add.outer(np.arange(20.0), np.arange(30.0)).astype(np.float32)
    z[5:8, 10:12] = -9999.0
    sec = 1.0 / 3600.0
    write_dem(tmp_path / "geo.tif", z, Affine(sec, 0, 7.0, 0, -sec, 45.0 + 10 * sec), "EPSG:4326", nodata=-9999.0)
    emap = load_terrain(tmp_path / "geo.tif")
    assert emap.geo is not None and emap.geo.crs_label == "EPSG:32632"
    east = Geod(ellps="WGS84").inv(7.0, 45.0, 7.0 + sec, 45.0)[2]
    assert emap.resolution_m == pytest.approx(east, abs=0.005)  # the finer (east) spacing, in metres
    assert emap.geo.nodata_filled >= 6  # the hole, and the slivers the rotated footprint leaves
    # pixel centres land on the map where their lon/lat say: z = row + column
    for row, col in ((0, 0), (1, 1), (18, 27), (19, 29), (15, 3)):
        x, y = emap.geo.from_lonlat(7.0 + (col + 0.5) * sec, 45.0 + (9.5 - row) * sec)
        assert emap.contains(float(x), float(y))
        assert emap.elevation(x, y) == pytest.approx(row + col, abs=0.6 if row in (0, 19) else 0.2)


def test_geo_reference_survives_both_file_types(tmp_path: Path) -> None:
    z = np.random.default_rng(1).uniform(100, 200, (12, 15)).astype(np.float32)
    write_dem(tmp_path / "utm.tif", z, Affine(30.0, 0, 500_000, 0, -30.0, 4_600_000), "EPSG:32633")
    emap = import_dem(tmp_path / "utm.tif", vertical_datum="EGM2008")
    assert emap.geo is not None and emap.geo.origin == (500_015.0, 4_600_000 - 11.5 * 30.0)
    np.testing.assert_array_equal(emap.elevations, z[::-1])  # a projected source keeps its pixels
    for suffix in (".tif", ".npz"):
        back = load_terrain(save_terrain(emap, tmp_path / f"t{suffix}"))
        assert back.geo == emap.geo and back.elevations.tobytes() == emap.elevations.tobytes()
    with rasterio.open(tmp_path / "t.tif") as src:  # a GIS sees the pixels where they were
        assert src.crs.to_epsg() == 32633 and src.xy(11, 0) == (500_015.0, 4_600_000 - 11.5 * 30.0)
        assert src.tags()["NOE_VERTICAL_DATUM"] == "EGM2008"


def test_resolution_alone_keeps_the_place_rescaling_drops_it(tmp_path: Path) -> None:
    z = np.add.outer(np.arange(11.0), np.arange(11.0)).astype(np.float32)
    write_dem(tmp_path / "utm.tif", z, Affine(10.0, 0, 500_000, 0, -10.0, 4_600_000), "EPSG:32633")
    coarse = import_dem(tmp_path / "utm.tif", resolution_m=20.0)
    assert coarse.resolution_m == 20.0 and coarse.geo == import_dem(tmp_path / "utm.tif").geo
    assert rescale_terrain(coarse, size_m=50.0).geo is None and rescale_terrain(coarse, relief_m=5.0).geo is None


def test_bbox_reads_only_its_window(tmp_path: Path) -> None:
    # 0.01-degree pixels over 1 x 1 degree; the box is 0.2 x 0.1 degrees
    n = 100
    z = np.add.outer(np.arange(n) * 10.0, np.arange(n)).astype(np.float32)  # row index * 10 + column
    write_dem(tmp_path / "deg.tif", z, Affine(0.01, 0, 10.0, 0, -0.01, 46.0), "EPSG:4326")
    emap = import_dem(tmp_path / "deg.tif", bbox=(10.4, 45.5, 10.6, 45.6), resolution_m=100.0)
    w, s, e, n_ = emap.geo.bounds_lonlat(emap.size_m)
    assert 10.39 < w < 10.41 and 10.59 < e < 10.61 and 45.49 < s < 45.51 and 45.59 < n_ < 45.61
    assert emap.z_min >= 10 * 39 + 39 and emap.z_max <= 10 * 51 + 61  # rows 40-50, columns 40-60 only
    same = import_dem(tmp_path / "deg.tif", bbox=(10.4, 45.5, 10.6, 45.6), bbox_crs="source", resolution_m=100.0)
    assert same.elevations.tobytes() == emap.elevations.tobytes()  # the source's CRS is lon/lat here
    utm = import_dem(tmp_path / "deg.tif", crs="EPSG:32632")
    x0, y0 = utm.geo.origin
    part = import_dem(save_terrain(utm, tmp_path / "utm.tif"), bbox=(x0 + 20_000, y0 + 20_000, x0 + 30_000, y0 + 30_000),
                      bbox_crs="source")
    assert part.geo.origin[0] - x0 == pytest.approx(20_000, abs=utm.resolution_m)
    assert part.size_m[0] == pytest.approx(10_000, abs=2 * utm.resolution_m)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"crs": "EPSG:999999"}, "unknown CRS"), ({"crs": "not a crs"}, "unknown CRS"),
     ({"crs": "EPSG:4326"}, "not projected"), ({"bbox": (20.0, 10.0, 21.0, 11.0)}, "outside the raster"),
     ({"bbox": (11.0, 45.5, 10.0, 45.6)}, "W < E"), ({"bbox": (200.0, 45.5, 210.0, 45.6)}, "not in degrees"),
     ({"resolution_m": -1.0}, "resolution_m")],
)
def test_bad_import_arguments(tmp_path: Path, kwargs: dict, match: str) -> None:
    write_dem(tmp_path / "deg.tif", np.zeros((10, 10)), Affine(0.01, 0, 10.0, 0, -0.01, 46.0), "EPSG:4326")
    with pytest.raises(NoeError, match=match):
        import_dem(tmp_path / "deg.tif", **kwargs)


def test_a_source_without_crs_cannot_take_lonlat(tmp_path: Path) -> None:
    np.save(tmp_path / "h.npy", np.zeros((5, 5)))
    with pytest.raises(NoeError, match="no CRS to project from"):
        import_dem(tmp_path / "h.npy", crs="EPSG:32633")
    with pytest.raises(NoeError, match="no CRS"):
        import_dem(tmp_path / "h.npy", bbox=(0.0, 0.0, 1.0, 1.0))
    assert import_dem(tmp_path / "h.npy", bbox=(1.0, 1.0, 3.0, 3.0), bbox_crs="source").shape == (3, 3)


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


def test_dem_over_the_cell_limit_is_read_pooled_down(tmp_path: Path, monkeypatch) -> None:
    import terrains.dem

    z = np.add.outer(np.arange(40.0), np.arange(60.0))
    write_dem(tmp_path / "big.tif", z, Affine(1.0, 0, 0, 0, -1.0, 40.0), "EPSG:32633")
    monkeypatch.setattr(terrains.dem, "MAX_CELLS", 600)  # a 2400-cell raster is 'too big' here
    emap = load_terrain(tmp_path / "big.tif")
    assert emap.shape == (20, 30) and emap.resolution_m == 2.0
    assert (emap.z_min, emap.z_max) == (2.0, 98.0)  # each 2 x 2 block's highest pixel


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
