"""Importing a crop of a 1-degree SRTM-sized tile: time and peak memory, against importing the whole tile.

    .venv/bin/python tests/bench/bench_import.py [--repeats 3] [--workdir DIR]

Writes a synthetic 3601 x 3601 int16 GeoTIFF in degrees (1 arc-second pixels over 7-8 E, 45-46 N, as
SRTM's tiles are, striped and deflated), then runs ``import_dem`` on it in a fresh process per repeat:
cropped to a 10 km x 10 km box (the target: at most 10 s and 2 GiB peak) and, as the baseline, the
whole tile. Each run reports wall and CPU seconds and the process's peak resident memory (imports
included: what a user's ``noe terrain import`` needs). The load average is printed at the start and
the end: on a shared machine the CPU time is the fairer figure.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
WEST, SOUTH = 7.0, 45.0
BOX_KM = 10.0

CHILD = r"""
import json, resource, sys, time
t, c = time.perf_counter(), time.process_time()
from terrains import import_dem
bbox = json.loads(sys.argv[2])
emap = import_dem(sys.argv[1], bbox=tuple(bbox) if bbox else None)
wall, cpu = time.perf_counter() - t, time.process_time() - c
print(json.dumps({"wall_s": wall, "cpu_s": cpu, "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "shape": list(emap.shape), "resolution_m": emap.resolution_m, "size_m": list(emap.size_m)}))
"""


def write_tile(path: Path) -> None:
    """A 3601 x 3601 int16 DEM in degrees, ridges of a few kilometres, 200-2200 m."""
    import numpy as np
    import rasterio
    from rasterio.transform import from_origin

    n = 3601
    step = 1.0 / 3600.0
    u = np.linspace(0.0, 1.0, n, dtype=np.float32)
    z = (1200 + 600 * np.sin(40 * u)[:, None] * np.cos(31 * u)[None, :]
         + 400 * np.sin(7 * u + 1)[:, None] + 5 * np.sin(900 * u)[None, :]).astype(np.int16)
    transform = from_origin(WEST - 0.5 * step, SOUTH + 1.0 + 0.5 * step, step, step)  # SRTM: centres on whole degrees
    with rasterio.open(path, "w", driver="GTiff", width=n, height=n, count=1, dtype="int16", crs="EPSG:4326",
                       transform=transform, nodata=-32768, compress="deflate") as dst:
        dst.write(z, 1)


def box() -> list[float]:
    """A 10 km x 10 km box (lon/lat) in the middle of the tile."""
    from pyproj import Geod

    geod = Geod(ellps="WGS84")
    lon, lat = WEST + 0.5, SOUTH + 0.5
    east, _, _ = geod.fwd(lon, lat, 90.0, BOX_KM * 1000.0)
    _, north, _ = geod.fwd(lon, lat, 0.0, BOX_KM * 1000.0)
    return [lon, lat, east, north]


def run(tile: Path, bbox: list[float] | None) -> dict:
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", CHILD, str(tile), json.dumps(bbox)], env=env, check=True,
                         capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--workdir", type=Path, default=None)
    args = parser.parse_args()
    print(f"load average at the start: {os.getloadavg()}", flush=True)
    with tempfile.TemporaryDirectory(dir=args.workdir) as tmp:
        tile = Path(tmp) / "tile.tif"
        write_tile(tile)
        print(f"tile: 3601 x 3601 int16, {tile.stat().st_size / 2**20:.1f} MiB on disk", flush=True)
        rows = []
        for name, bbox in ((f"crop to a {BOX_KM:g} km box", box()), ("the whole tile (baseline)", None)):
            runs = [run(tile, bbox) for _ in range(args.repeats)]
            med = {k: statistics.median(r[k] for r in runs) for k in ("wall_s", "cpu_s", "peak_mib")}
            rows.append((name, med, runs[0]))
    print("\n| import | wall | CPU | peak memory | grid | spacing |\n| --- | ---: | ---: | ---: | --- | ---: |")
    for name, med, first in rows:
        print(f"| {name} | {med['wall_s']:.2f} s | {med['cpu_s']:.2f} s | {med['peak_mib']:.0f} MiB | "
              f"{first['shape'][1]} x {first['shape'][0]} | {first['resolution_m']:.2f} m |")
    crop, whole = rows[0][1], rows[1][1]
    print(f"\nratio whole / crop: wall {whole['wall_s'] / crop['wall_s']:.1f}x, CPU {whole['cpu_s'] / crop['cpu_s']:.1f}x, "
          f"peak memory {whole['peak_mib'] / crop['peak_mib']:.1f}x")
    print(f"load average at the end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
