"""How an imported map compares with its source at every source pixel: matplotlib's Jacksboro DEM.

    .venv/bin/python tests/bench/bench_resampling.py

For the import as shipped (warp, then every pixel the surface passes under lifts the nodes around
it: ``terrains.dem.cover``) at the default spacing and coarser and finer ones, and for the
alternatives docs/terrains.md weighs (the warp alone, bilinear, cubic or max, without the lift),
one line each: the map's z range and relief against the source's 236-1076 m, and the map's surface
minus the source at each of its 138,632 pixel centres (lowest: how far a pixel stands above the
map, negative; median, mean, highest), with the corner checks of tests/terrains/test_geo.py.
"""

from __future__ import annotations

import itertools
import os
from contextlib import contextmanager
from pathlib import Path

import matplotlib
import numpy as np
import rasterio.warp
from pyproj import Geod
from rasterio.enums import Resampling
from rasterio.transform import from_origin, xy

import terrains.dem
from terrains import import_dem

JACKSBORO = Path(matplotlib.get_data_path()) / "sample_data" / "jacksboro_fault_dem.npz"
GEOD = Geod(ellps="WGS84")


@contextmanager
def warp_only(resampling: Resampling | None):
    """The import without the lift, and with ``resampling`` in place of the shipped kernel (None: kept)."""
    cover, reproject = terrains.dem.cover, rasterio.warp.reproject

    def swapped(*args, **kwargs):
        if resampling is not None:
            kwargs["resampling"] = resampling
        return reproject(*args, **kwargs)

    terrains.dem.cover, rasterio.warp.reproject = (lambda *a: None), swapped
    try:
        yield
    finally:
        terrains.dem.cover, rasterio.warp.reproject = cover, reproject


def line(name: str, resolution_m: float | None, z: np.ndarray, t) -> str:
    emap = import_dem(JACKSBORO, resolution_m=resolution_m)
    rows, cols = np.mgrid[0 : z.shape[0], 0 : z.shape[1]]
    lon, lat = (np.asarray(v) for v in xy(t, rows.ravel(), cols.ravel()))
    above = np.asarray(emap.elevation(*emap.geo.from_lonlat(lon, lat))) - z.ravel()
    corner_rows, corner_cols = np.array([0, 0, z.shape[0] - 1, z.shape[0] - 1]), np.array([0, z.shape[1] - 1] * 2)
    clon, clat = (np.asarray(v) for v in xy(t, corner_rows, corner_cols))
    cx, cy = emap.geo.from_lonlat(clon, clat)
    distance = max(abs(np.hypot(cx[a] - cx[b], cy[a] - cy[b]) / GEOD.inv(clon[a], clat[a], clon[b], clat[b])[2] - 1)
                   for a, b in itertools.combinations(range(4), 2))
    back = np.max(GEOD.inv(clon, clat, *emap.geo.to_lonlat(cx, cy))[2])
    return (f"| {name} | {emap.resolution_m:.2f} m | {emap.z_min:.2f}-{emap.z_max:.2f} m | "
            f"{emap.z_max - emap.z_min:.2f} m | {above.min():.2f} | {np.median(above):.2f} | {above.mean():.2f} | "
            f"{above.max():.1f} | {100 * distance:.3f} % | {1000 * back:.3f} mm |")


def main() -> None:
    print(f"load average at the start: {os.getloadavg()}")
    with np.load(JACKSBORO) as d:
        z = d["elevation"].astype(np.float64)
        t = from_origin(float(d["xmin"]), float(d["ymin"]), float(d["dx"]), float(d["dy"]))  # ymin: the north edge
    print(f"source: {z.shape[1]} x {z.shape[0]} pixels, {z.min():g}-{z.max():g} m, relief {z.max() - z.min():g} m\n")
    print("| import | spacing | z | relief | map - source: lowest | median | mean | highest | corner distances | "
          "corners back |\n| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for resolution_m in (None, 40.0, 150.0, 300.0):
        print(line("shipped", resolution_m, z, t))
    for name, resampling, resolution_m in (("bilinear, no lift", None, None), ("cubic, no lift", Resampling.cubic, None),
                                           ("average, no lift", None, 150.0), ("max, no lift", Resampling.max, 150.0)):
        with warp_only(resampling):
            print(line(name, resolution_m, z, t))
    print(f"\nload average at the end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
