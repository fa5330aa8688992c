"""Missions: every format read back by an independent reader, legs inside the band, refusals in one line."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from pygeoif.factories import shape
from pymavlink import mavwp
from pyproj import Geod

import noe
from models.config import ExpertConfig
from models.mission import (
    FORMATS,
    MissionError,
    build_mission,
    export_mission,
    mission_vehicle,
    reduce_to_legs,
)
from terrains import ElevationLayers, ElevationMap, GeoReference, NoeError, save_terrain
from terrains.polyline import densify

GEOD = Geod(ellps="WGS84")
KML = "{http://www.opengis.net/kml/2.2}"


@pytest.fixture(scope="module")
def placed(small_terrain: ElevationMap) -> ElevationMap:
    """The small hills at 0.4 of their height (gentle enough to follow within the climb limit), placed in
    UTM 33N near 45 N with heights 300 m above EGM96."""
    geo = GeoReference("EPSG:32633", (500_000.0, 4_980_000.0), vertical_datum="EGM96")
    return ElevationMap(0.4 * small_terrain.elevations + np.float32(300.0), small_terrain.resolution_m, geo)


def weaving_path(emap: ElevationMap, agl_m: float = 10.0) -> dict:
    """A path.json of a weave over the hills at ``agl_m`` above the ground, sampled every 0.15 m."""
    t = np.linspace(0.0, 1.0, 4000)
    x = 10.0 + 100.0 * t
    y = 60.0 + 35.0 * np.sin(2.5 * np.pi * t)
    dense = densify(np.column_stack([x, y, np.zeros_like(x)]), 0.15)
    dense[:, 2] = np.asarray(emap.elevation(dense[:, 0], dense[:, 1])) + agl_m
    return {"planner": "expert", "feasible": True, "waypoints": dense.tolist(), "length_m": 1.0}


def read_back(text: str, fmt: str, tmp_path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lon, lat, altitude) of the waypoints, read by a reader that is not the writer."""
    if fmt == "wpl":
        (tmp_path / "m.waypoints").write_text(text)
        loader = mavwp.MAVWPLoader()
        loader.load(str(tmp_path / "m.waypoints"))
        items = [loader.wp(i) for i in range(1, loader.count())]  # item 0 is home
        assert all(w.command == 16 for w in items)
        return np.array([w.y for w in items]), np.array([w.x for w in items]), np.array([w.z for w in items])
    if fmt == "qgc":
        plan = json.loads(text)
        assert plan["fileType"] == "Plan" and plan["version"] == 1
        items = plan["mission"]["items"]
        assert all(i["type"] == "SimpleItem" and i["command"] == 16 and i["params"][1] > 0 for i in items)
        return tuple(np.array([i["params"][k] for i in items]) for k in (5, 4, 6))  # type: ignore[return-value]
    if fmt == "geojson":
        feature = json.loads(text)["features"][0]
        coords = np.array(shape(feature["geometry"]).coords)
        return coords[:, 0], coords[:, 1], coords[:, 2]
    root = ET.fromstring(text)
    line = root.find(f".//{KML}LineString/{KML}coordinates")
    assert line is not None and line.text is not None
    coords = np.array([[float(v) for v in c.split(",")] for c in line.text.split()])
    return coords[:, 0], coords[:, 1], coords[:, 2]


@pytest.mark.parametrize("altitude", ["amsl", "relative", "terrain"])
@pytest.mark.parametrize("fmt", FORMATS)
def test_every_format_reads_back_within_tolerance(placed: ElevationMap, tmp_path: Path, fmt: str,
                                                  altitude: str) -> None:
    path = weaving_path(placed)
    mission = build_mission(path, placed, altitude)
    if fmt == "kml" and altitude == "relative":
        with pytest.raises(MissionError, match="KML has no altitude relative to home"):
            export_mission(path, placed, fmt, altitude)
        return
    lon, lat, alt = read_back(export_mission(path, placed, fmt, altitude), fmt, tmp_path)
    assert len(lon) == len(mission.positions) >= 3
    # back to the map through pyproj, against the waypoints in map metres
    x, y = placed.geo.from_lonlat(lon, lat)
    assert np.max(np.hypot(x - mission.positions[:, 0], y - mission.positions[:, 1])) < 0.5
    ground = np.asarray(placed.elevation(mission.positions[:, 0], mission.positions[:, 1]))
    above = {"amsl": 0.0, "relative": ground[0], "terrain": ground}[altitude]
    assert np.max(np.abs(alt + above - mission.positions[:, 2])) < 0.1
    if altitude == "terrain":
        assert np.allclose(alt, 10.0, atol=0.01)  # the weave flies 10 m above the ground


def test_home_and_frames(placed: ElevationMap, tmp_path: Path) -> None:
    path = weaving_path(placed)
    plan = json.loads(export_mission(path, placed, "qgc", "relative"))["mission"]
    start = path["waypoints"][0]
    home_lat, home_lon, home_alt = plan["plannedHomePosition"]
    assert home_alt == pytest.approx(placed.elevation(start[0], start[1]), abs=1e-6)
    assert {i["frame"] for i in plan["items"]} == {3} and plan["items"][0]["Altitude"] == pytest.approx(10.0, abs=1e-3)
    (tmp_path / "m.waypoints").write_text(export_mission(path, placed, "wpl", "terrain", acceptance_radius_m=7.5))
    loader = mavwp.MAVWPLoader()
    loader.load(str(tmp_path / "m.waypoints"))
    home = loader.wp(0)
    assert (home.frame, home.current) == (0, 1) and home.z == pytest.approx(home_alt, abs=1e-5)
    assert GEOD.inv(home.y, home.x, home_lon, home_lat)[2] < 0.2
    assert all(loader.wp(i).frame == 10 and loader.wp(i).param2 == 7.5 for i in range(1, loader.count()))


def test_reduced_legs_stay_inside_the_band(placed: ElevationMap) -> None:
    path = weaving_path(placed, agl_m=9.0)
    p = np.asarray(path["waypoints"])
    layers = ElevationLayers.build(placed)
    keep = reduce_to_legs(p, layers)
    assert keep[0] == 0 and keep[-1] == len(p) - 1 and 3 <= len(keep) < len(p) / 20
    legs = densify(p[keep], 0.01)  # independent of the reduction's own step
    assert layers.contains(legs[:, 0], legs[:, 1], legs[:, 2]).all()
    # a straight chord from start to goal would not: the reduction had something to do
    chord = densify(p[[0, -1]], 0.01)
    assert not layers.contains(chord[:, 0], chord[:, 1], chord[:, 2]).all()


def test_a_path_that_leaves_the_band_is_refused_with_where_and_by_how_much(placed: ElevationMap) -> None:
    path = weaving_path(placed)
    p = np.asarray(path["waypoints"])
    p[1800:2400, 2] -= 7.0 * np.hanning(600)  # down to 3 m above the ground: under the 5 m layer
    with pytest.raises(MissionError, match=r"outside the elevation layers .* m along the path, at \(.*\), by 2\.\d\d m "
                                           r"\(lat 4\d\.\d+, lon 1[45]\.\d+\)"):
        build_mission({**path, "waypoints": p.tolist()}, placed, "amsl")


def test_a_real_expert_path_becomes_a_mission(placed: ElevationMap) -> None:
    from models.expert.planner import ExpertPlanner
    from models.path import Waypoint

    config = ExpertConfig(time_budget_s=2.0)
    planned = ExpertPlanner(placed, config).plan(Waypoint(20.0, 20.0), Waypoint(100.0, 95.0), seed=1)
    assert planned.feasible, planned.reason
    mission = build_mission(planned.to_json(placed), placed, "amsl", config)
    assert 2 <= len(mission.positions) < len(planned.positions) / 10
    np.testing.assert_allclose(mission.positions[[0, -1]], planned.positions[[0, -1]])


@pytest.mark.parametrize(
    ("change", "match"),
    [({"fmt": "gpx"}, "unknown mission format 'gpx'"), ({"altitude": "agl"}, "unknown altitude reference"),
     ({"path": {"waypoints": [[1, 2, 3]]}}, "at least two"), ({"path": {"planner": "x"}}, "needs a path"),
     ({"path": {"waypoints": [[1, 2, 3], [4, float("nan"), 6]]}}, "NaN"), ({"radius": -1.0}, "acceptance radius"),
     ({"emap": "local"}, "no geo-reference")],
)
def test_bad_requests_are_one_line(placed: ElevationMap, small_terrain: ElevationMap, change: dict, match: str) -> None:
    args = {"path": weaving_path(placed), "emap": placed, "fmt": "qgc", "altitude": "amsl", "radius": None} | change
    emap = small_terrain if args["emap"] == "local" else args["emap"]
    with pytest.raises(NoeError, match=match) as info:
        export_mission(args["path"], emap, args["fmt"], args["altitude"], acceptance_radius_m=args["radius"])
    assert "\n" not in str(info.value)


def test_noe_mission_command(placed: ElevationMap, tmp_path: Path, capsys) -> None:
    save_terrain(placed, tmp_path / "t.tif")
    (tmp_path / "path.json").write_text(json.dumps(weaving_path(placed)))
    argv = ["mission", str(tmp_path / "path.json"), "--terrain", str(tmp_path / "t.tif"), "--format", "wpl",
            "--altitude", "relative", "--out", str(tmp_path / "m.waypoints")]
    assert noe.main(argv) == 0
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(tmp_path / "m.waypoints")) >= 4 and "waypoints from" in capsys.readouterr().err
    bad = {"format": ["--format", "gpx"], "band": ["--max-clearance-m", "9.5"],
           "local terrain": ["--terrain", str(save_terrain(ElevationMap(placed.elevations, 1.0), tmp_path / "l.npz"))]}
    for name, extra in bad.items():
        before = sorted(p.name for p in tmp_path.iterdir())
        out = tmp_path / f"{name}.plan"
        rc = noe.main(argv[:-1] + [str(out)] + extra)
        err = capsys.readouterr().err
        assert rc == 2 and err.count("\n") == 1 and err.startswith("noe: error: "), (name, err)
        assert sorted(p.name for p in tmp_path.iterdir()) == before, name


LOW_WING = """name = "low-wing"
turn_radius_m = 7.5
max_climb_rad = 0.6
max_descent_rad = 0.6
cruise_speed_mps = 8.0
min_clearance_m = 2.0
max_clearance_m = 12.0
horizon_m = 200.0
"""


def test_mission_vehicle_is_the_one_named_else_the_paths() -> None:
    assert mission_vehicle(None, None) == "paper"
    assert mission_vehicle("fixed-wing", None) == "fixed-wing"
    assert mission_vehicle(None, "fixed-wing") == "fixed-wing" == mission_vehicle("fixed-wing", "fixed-wing")
    with pytest.raises(MissionError, match="planned for vehicle 'paper', not 'fixed-wing'"):
        mission_vehicle("paper", "fixed-wing")
    with pytest.raises(MissionError, match="must be a profile's name"):
        mission_vehicle(3, None)


def test_noe_mission_takes_the_vehicles_band_and_turn_radius(placed: ElevationMap, tmp_path: Path, capsys) -> None:
    save_terrain(placed, tmp_path / "t.tif")
    (tmp_path / "low.toml").write_text(LOW_WING)
    path = weaving_path(placed)  # 10 m above the ground: inside paper's 5-15 m and low-wing's 2-12 m
    (tmp_path / "path.json").write_text(json.dumps(path))

    def run(out: str, *extra: str, path_file: str = "path.json") -> tuple[int, str]:
        argv = ["mission", str(tmp_path / path_file), "--terrain", str(tmp_path / "t.tif"), "--format", "wpl",
                "--out", str(tmp_path / out), *extra]
        return noe.main(argv), capsys.readouterr().err

    def radii(out: str) -> set[float]:
        loader = mavwp.MAVWPLoader()
        loader.load(str(tmp_path / out))
        return {loader.wp(i).param2 for i in range(1, loader.count())}

    rc, err = run("low.waypoints", "--vehicle", str(tmp_path / "low.toml"))
    assert rc == 0 and "vehicle low-wing, legs inside 2-12 m" in err and radii("low.waypoints") == {7.5}
    rc, err = run("wide.waypoints", "--vehicle", str(tmp_path / "low.toml"), "--max-clearance-m", "30")
    assert rc == 0 and "legs inside 2-30 m" in err  # an edge given overrides the profile's
    rc, err = run("paper.waypoints")
    assert rc == 0 and "vehicle paper, legs inside 5-15 m" in err and radii("paper.waypoints") == {3.0}
    (tmp_path / "planned.json").write_text(json.dumps({**path, "vehicle": "fixed-wing"}))
    bad = {"cannot be flown in the band 50-120 m": ("path.json", "fixed-wing"),
           "planned for vehicle 'fixed-wing', not 'low-wing'": ("planned.json", str(tmp_path / "low.toml")),
           "unknown vehicle 'glider'": ("path.json", "glider")}
    for match, (path_file, vehicle) in bad.items():
        before = sorted(p.name for p in tmp_path.iterdir())
        rc, err = run("refused.waypoints", "--vehicle", vehicle, path_file=path_file)
        assert rc == 2 and err.count("\n") == 1 and match in err, (match, err)
        assert sorted(p.name for p in tmp_path.iterdir()) == before
