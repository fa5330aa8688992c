"""``noe terrain``: real files in and out through the command line; every bad input is one line, exit 2."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib
import numpy as np
import pytest
import rasterio
from rasterio.transform import Affine

import noe
from terrains import default_terrain, load_terrain, terrain_id

JACKSBORO = Path(matplotlib.get_data_path()) / "sample_data" / "jacksboro_fault_dem.npz"


def run(capsys, *argv: str) -> tuple[int, str, str]:
    rc = noe.main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_generate_info_round_trip(tmp_path: Path, capsys) -> None:
    out = tmp_path / "t.tif"
    rc, _, err = run(capsys, "terrain", "generate", "--out", str(out), "--seed", "4", "--size-m", "100",
                     "--relief-m", "20", "--resolution-m", "0.5")
    assert rc == 0 and "wrote" in err
    rc, stdout, _ = run(capsys, "terrain", "info", str(out))
    info = json.loads(stdout)
    assert rc == 0
    assert info["size_m"] == [100.0, 100.0] and info["resolution_m"] == 0.5
    assert info["z_min"] == 0.0 and info["z_max"] == pytest.approx(20.0, abs=1e-3)
    assert 0.0 < info["z_mean"] < 20.0


def test_generate_without_seed_is_the_default_terrain(tmp_path: Path, capsys) -> None:
    rc, _, _ = run(capsys, "terrain", "generate", "--out", str(tmp_path / "d.npz"))
    assert rc == 0
    made = load_terrain(tmp_path / "d.npz")
    assert made.elevations.tobytes() == default_terrain().elevations.tobytes()
    assert terrain_id(made) == terrain_id(default_terrain())


def test_import_a_real_geotiff(tmp_path: Path, capsys) -> None:
    # A UTM DEM at 30 m with a nodata patch, 3 km x 2.1 km, heights 400-1200 m: scaled down as the paper did.
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:71, 0:101]
    z = 400 + 800 * np.exp(-((x - 60) ** 2 + (y - 30) ** 2) / 400.0) + rng.uniform(0, 5, x.shape)
    z[10:14, 20:25] = -32768
    dem = tmp_path / "dem.tif"
    with rasterio.open(dem, "w", driver="GTiff", width=101, height=71, count=1, dtype="float32",
                       transform=Affine(30.0, 0, 500000, 0, -30.0, 4.6e6), crs="EPSG:32633", nodata=-32768) as dst:
        dst.write(z.astype(np.float32), 1)
    out = tmp_path / "scaled.tif"
    rc, _, err = run(capsys, "terrain", "import", str(dem), "--out", str(out), "--size-m", "300", "--relief-m", "30",
                     "--resolution-m", "2")
    assert rc == 0, err
    emap = load_terrain(out)
    assert emap.size_m == (300.0, 210.0) and emap.resolution_m == 2.0
    assert emap.z_min == pytest.approx(0.0, abs=1e-4) and emap.z_max == pytest.approx(30.0, rel=1e-4)
    # the peak (column 60, row 30 from the north) lands at x = 60 * 3, y = (70 - 30) * 3 after scaling by 1/10
    iy, ix = np.unravel_index(np.argmax(emap.elevations), emap.shape)
    assert abs(ix * 2.0 - 180.0) <= 4.0 and abs(iy * 2.0 - 120.0) <= 4.0


def test_import_jacksboro_at_true_size_and_info(tmp_path: Path, capsys) -> None:
    out = tmp_path / "jacksboro.tif"
    rc, _, err = run(capsys, "terrain", "import", str(JACKSBORO), "--out", str(out), "--bbox=-84.3,36.5,-84.2,36.6",
                     "--resolution-m", "50", "--vertical-datum", "NAVD88")
    assert rc == 0, err
    assert "EPSG:32616" in err and "filled from the nearest valid node" in err
    rc, stdout, _ = run(capsys, "terrain", "info", str(out))
    info = json.loads(stdout)
    assert info["crs"] == "EPSG:32616" and info["vertical_datum"] == "NAVD88" and info["resolution_m"] == 50.0
    w, s, e, n = info["bounds_lonlat"]
    assert -84.31 < w < -84.29 and -84.21 < e < -84.19 and 36.49 < s < 36.51 and 36.59 < n < 36.61
    assert 8_500 < info["size_m"][0] < 9_500 and 10_500 < info["size_m"][1] < 11_500  # true size
    rc, _, err = run(capsys, "terrain", "import", str(JACKSBORO), "--out", str(tmp_path / "j.npz"))
    assert rc == 0 and "vertical datum unknown" in err
    rc, stdout, _ = run(capsys, "terrain", "info", str(tmp_path / "j.npz"))
    assert json.loads(stdout)["crs"] == "EPSG:32616" and json.loads(stdout)["z_max"] > 1000


def test_mesh_command(tmp_path: Path, capsys) -> None:
    run(capsys, "terrain", "generate", "--out", str(tmp_path / "t.npz"), "--size-m", "50")
    rc, _, err = run(capsys, "terrain", "mesh", str(tmp_path / "t.npz"), "--out", str(tmp_path / "t.glb"),
                     "--max-faces", "1000")
    assert rc == 0 and (tmp_path / "t.glb").stat().st_size > 0 and "faces" in err


def _bad_inputs(tmp: Path) -> dict[str, list[str]]:
    (tmp / "junk.tif").write_bytes(b"II*\x00garbage")
    with rasterio.open(tmp / "empty.tif", "w", driver="GTiff", width=5, height=5, count=1, dtype="float32",
                       transform=Affine(1, 0, 0, 0, -1, 5), nodata=-9999) as dst:
        dst.write(np.full((5, 5), -9999, np.float32), 1)
    np.save(tmp / "nan.npy", np.array([[1.0, np.nan], [2.0, 3.0]]))
    np.save(tmp / "ok.npy", np.array([[1.0, 0.0], [2.0, 3.0]]))
    out = str(tmp / "out.tif")
    return {
        "missing": ["terrain", "import", str(tmp / "missing.tif"), "--out", out],
        "unreadable": ["terrain", "import", str(tmp / "junk.tif"), "--out", out],
        "no valid cells": ["terrain", "import", str(tmp / "empty.tif"), "--out", out],
        "nan": ["terrain", "import", str(tmp / "nan.npy"), "--out", out],
        "negative size": ["terrain", "generate", "--out", out, "--size-m", "-820"],
        "negative import size": ["terrain", "import", str(tmp / "ok.npy"), "--out", out, "--size-m", "-1"],
        "100-million cells": ["terrain", "generate", "--out", out, "--resolution-m", "0.08"],
        "100-million cells on import": ["terrain", "import", str(tmp / "ok.npy"), "--out", out, "--size-m", "820",
                                        "--resolution-m", "0.08"],
        "unknown output type": ["terrain", "generate", "--out", str(tmp / "out.png")],
        "info of a missing file": ["terrain", "info", str(tmp / "missing.npz")],
        "a CRS pyproj does not know": ["terrain", "import", str(tmp / "empty.tif"), "--out", out, "--crs", "EPSG:999999"],
        "a bbox outside the raster": ["terrain", "import", str(JACKSBORO), "--out", out, "--bbox=10,10,11,11"],
        "lon/lat bbox on a DEM without CRS": ["terrain", "import", str(tmp / "ok.npy"), "--out", out, "--bbox=0,0,1,1"],
    }


BAD_CASES = [
    "missing", "unreadable", "no valid cells", "nan", "negative size", "negative import size",
    "100-million cells", "100-million cells on import", "unknown output type", "info of a missing file",
    "a CRS pyproj does not know", "a bbox outside the raster", "lon/lat bbox on a DEM without CRS",
]


@pytest.mark.parametrize("case", BAD_CASES)
def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, capsys, case: str) -> None:
    argv = _bad_inputs(tmp_path)[case]
    before = {p.name for p in tmp_path.iterdir()}
    rc, stdout, err = run(capsys, *argv)
    assert rc == 2
    assert stdout == ""
    lines = err.strip("\n").split("\n")
    assert len(lines) == 1 and lines[0].startswith("noe: error: "), err
    assert {p.name for p in tmp_path.iterdir()} == before  # nothing written, not even a temporary file
