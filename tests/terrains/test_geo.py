"""Geo-reference: matplotlib's Jacksboro USGS DEM at its true size, lon/lat both ways, one-line errors."""

from __future__ import annotations

import itertools
from pathlib import Path

import matplotlib
import numpy as np
import pytest
from pyproj import Geod
from rasterio.transform import from_origin, xy

from terrains import ElevationMap, GeoError, GeoReference, NoeError, import_dem, map_xy
from terrains.geo import path_geo, point_xyz

JACKSBORO = Path(matplotlib.get_data_path()) / "sample_data" / "jacksboro_fault_dem.npz"
GEOD = Geod(ellps="WGS84")


@pytest.fixture(scope="module")
def jacksboro() -> ElevationMap:
    return import_dem(JACKSBORO)


def source_transform():
    """rasterio's own transform of the sample: its ``ymin`` (36.7329) is the *northern* edge, row 0 on it."""
    with np.load(JACKSBORO) as d:
        assert float(d["ymin"]) > float(d["ymax"])  # the trap the importer must see through
        return from_origin(float(d["xmin"]), float(d["ymin"]), float(d["dx"]), float(d["dy"])), d["elevation"]


def test_jacksboro_true_size_in_utm_16n(jacksboro: ElevationMap) -> None:
    geo = jacksboro.geo
    assert geo is not None and geo.crs_label == "EPSG:32616" and geo.vertical_datum == "unknown"
    _, z = source_transform()
    assert float(z.max() - z.min()) == 840.0  # 236..1076 m in the source
    assert jacksboro.z_max - jacksboro.z_min == pytest.approx(840.0, abs=2.0)  # 838.5 m: the lowest valley 3.5 m up
    assert 1076.0 <= jacksboro.z_max < 1081.0 and 236.0 <= jacksboro.z_min < 241.0  # no hill lower, no valley deeper
    sx, sy = jacksboro.size_m
    assert 30_000 < sx < 31_500 and 31_800 < sy < 33_000  # the source's footprint and its rotated slivers
    w, s, e, n = geo.bounds_lonlat(jacksboro.size_m)
    assert w <= -84.41 and e >= -84.08 and s <= 36.447 and n >= 36.732


def corners() -> tuple[np.ndarray, np.ndarray]:
    t, z = source_transform()
    rows, cols = np.array([0, 0, z.shape[0] - 1, z.shape[0] - 1]), np.array([0, z.shape[1] - 1, 0, z.shape[1] - 1])
    lon, lat = xy(t, rows, cols)
    return np.asarray(lon), np.asarray(lat)


def test_corner_distances_on_the_map_match_the_geodesic(jacksboro: ElevationMap) -> None:
    lon, lat = corners()
    x, y = jacksboro.geo.from_lonlat(lon, lat)
    assert jacksboro.contains(x, y).all()
    for i, j in itertools.combinations(range(4), 2):
        on_map = float(np.hypot(x[i] - x[j], y[i] - y[j]))
        geodesic = GEOD.inv(lon[i], lat[i], lon[j], lat[j])[2]
        assert on_map == pytest.approx(geodesic, rel=0.002), (i, j)
    # 30.05 km east-west at the middle latitude, 31.81 km north-south (pixel edges to pixel edges)
    mid = 0.5 * (lat[0] + lat[2])
    assert GEOD.inv(-84.41375, mid, -84.41375 + 403 / 1200, mid)[2] == pytest.approx(30_050, abs=10)


def test_corners_map_back_within_a_metre(jacksboro: ElevationMap) -> None:
    lon, lat = corners()
    back_lon, back_lat = jacksboro.geo.to_lonlat(*jacksboro.geo.from_lonlat(lon, lat))
    assert np.max(GEOD.inv(lon, lat, back_lon, back_lat)[2]) < 1.0
    # the map's own corner nodes, through the GeoReference, against PROJ as rasterio calls it
    from rasterio.warp import transform

    sx, sy = jacksboro.size_m
    mx, my = np.array([0, sx, 0, sx]), np.array([0, 0, sy, sy])
    wx, wy = jacksboro.geo.to_world(mx, my)
    rlon, rlat = transform(jacksboro.geo.crs_wkt, "EPSG:4326", wx.tolist(), wy.tolist())
    glon, glat = jacksboro.geo.to_lonlat(mx, my)
    assert np.max(GEOD.inv(glon, glat, rlon, rlat)[2]) < 1.0


def test_heights_land_where_the_source_has_them(jacksboro: ElevationMap) -> None:
    t, z = source_transform()
    rng = np.random.default_rng(0)
    rows, cols = rng.integers(2, z.shape[0] - 2, 400), rng.integers(2, z.shape[1] - 2, 400)
    lon, lat = xy(t, rows, cols)
    x, y = jacksboro.geo.from_lonlat(lon, lat)
    error = np.asarray(jacksboro.elevation(x, y)) - z[rows, cols]
    assert (error >= 0).all()  # the map is nowhere below the source's pixels
    assert np.median(error) < 2.0  # 75-93 m pixels on steep ridges; the map 32 km off would be hundreds
    peak = np.unravel_index(np.argmax(z), z.shape)
    px, py = jacksboro.geo.from_lonlat(*xy(t, *peak))
    assert jacksboro.elevation(px, py) == pytest.approx(1076.0, abs=15.0)


def test_map_xy_and_its_errors(jacksboro: ElevationMap) -> None:
    x, y = map_xy(jacksboro, -84.25, 36.6)
    lon, lat = jacksboro.geo.to_lonlat(x, y)
    assert GEOD.inv(-84.25, 36.6, float(lon), float(lat))[2] < 0.01
    with pytest.raises(GeoError, match="outside the map"):
        map_xy(jacksboro, -85.0, 36.6)
    with pytest.raises(GeoError, match="not a place on the Earth"):
        map_xy(jacksboro, -84.25, 136.6)
    with pytest.raises(GeoError, match="finite"):
        map_xy(jacksboro, float("nan"), 36.6)
    with pytest.raises(GeoError, match="no geo-reference"):
        map_xy(ElevationMap(np.zeros((3, 3)), 1.0), -84.25, 36.6)


def test_point_xyz_takes_map_metres_or_degrees(jacksboro: ElevationMap) -> None:
    from types import SimpleNamespace as P

    assert point_xyz(jacksboro, "start", P(x=10.0, y=20.0)) == (10.0, 20.0, None)
    assert point_xyz(jacksboro, "start", P(x=10.0, y=20.0, z=900.0)) == (10.0, 20.0, 900.0)
    x, y, z = point_xyz(jacksboro, "goal", P(lat=36.6, lon=-84.25, alt_m=800.0))
    assert (x, y) == map_xy(jacksboro, -84.25, 36.6) and z == 800.0
    bad = {"not both": P(x=1.0, y=2.0, lat=36.6, lon=-84.25), "got neither": P(z=3.0),
           "alt_m goes with": P(x=1.0, y=2.0, alt_m=3.0), "z goes with": P(lat=36.6, lon=-84.25, z=3.0),
           "lat, lon and optionally": P(lat=36.6), "outside the map": P(lat=36.6, lon=-90.0)}
    for match, point in bad.items():
        with pytest.raises(GeoError, match=match):
            point_xyz(jacksboro, "start", point)
    with pytest.raises(GeoError, match="no geo-reference"):
        point_xyz(ElevationMap(np.zeros((3, 3)), 1.0), "start", P(lat=36.6, lon=-84.25))


def test_path_geo_places_each_waypoint(jacksboro: ElevationMap) -> None:
    positions = np.array([[1000.0, 2000.0, 900.0], [15000.0, 16000.0, 700.0]])
    placed, agl = path_geo(jacksboro, positions)
    lon, lat = jacksboro.geo.to_lonlat(positions[:, 0], positions[:, 1])
    np.testing.assert_array_equal(placed, np.column_stack([lon, lat, positions[:, 2]]))
    np.testing.assert_allclose(agl, positions[:, 2] - jacksboro.elevation(positions[:, 0], positions[:, 1]))
    with pytest.raises(GeoError, match="no geo-reference"):
        path_geo(ElevationMap(np.zeros((3, 3)), 1.0), positions)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"crs_wkt": "EPSG:0"}, "unknown CRS"), ({"crs_wkt": "EPSG:4326"}, "not projected"),
     ({"origin": (1.0, float("inf"))}, "origin"), ({"origin": "ab"}, "origin"), ({"vertical_datum": " "}, "vertical_datum"),
     ({"nodata_filled": -1}, "nodata_filled")],
)
def test_geo_reference_validates_its_fields(kwargs: dict, match: str) -> None:
    fields = {"crs_wkt": "EPSG:32616", "origin": (0.0, 0.0)} | kwargs
    with pytest.raises(NoeError, match=match):
        GeoReference(**fields)


def test_feet_crs_maps_metres_to_feet() -> None:
    geo = GeoReference("EPSG:2227", (6_000_000.0, 2_000_000.0))  # California zone 3, US survey feet
    assert geo.metres_per_unit == pytest.approx(0.3048006, rel=1e-6)
    wx, wy = geo.to_world(0.3048006096, 0.0)
    assert float(wx) == pytest.approx(6_000_001.0) and float(wy) == 2_000_000.0
    lon, lat = geo.to_lonlat(100.0, 200.0)
    x, y = geo.from_lonlat(lon, lat)
    assert float(x) == pytest.approx(100.0, abs=1e-6) and float(y) == pytest.approx(200.0, abs=1e-6)
