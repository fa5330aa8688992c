"""The independent verification catches each kind of violation, and the `noe expert` command."""

from __future__ import annotations

import json

import numpy as np
import pytest

import noe
from models.config import ExpertConfig
from models.expert.verification import horizontal_curvature, verify_joined, verify_path
from terrains import ElevationLayers, save_terrain


def _line(z: float, n: int = 200) -> np.ndarray:
    return np.column_stack([np.linspace(10, 60, n), np.full(n, 50.0), np.full(n, z)])


def test_a_level_line_inside_the_band_passes(flat_terrain) -> None:
    check = verify_path(_line(18.0), flat_terrain)
    assert check.ok and check.between_layers
    assert check.min_clearance_m == pytest.approx(8.0) and check.min_layer_margin_m == pytest.approx(3.0)
    assert check.max_curvature_per_m == pytest.approx(0.0, abs=1e-9) and check.max_climb_rad == pytest.approx(0.0)


@pytest.mark.parametrize("z, margin", [(14.0, -1.0), (26.0, -1.0)])
def test_leaving_the_band_fails(flat_terrain, z: float, margin: float) -> None:
    check = verify_path(_line(z), flat_terrain)
    assert not check.between_layers and not check.ok
    assert check.min_layer_margin_m == pytest.approx(margin)
    assert "leaves the elevation layers by 1.00 m" in check.describe()


def test_a_dip_between_samples_is_caught(small_terrain) -> None:
    """Two samples on either side of a hill, both inside the band: the straight segment is not."""
    cfg = ExpertConfig()
    ends = np.array([[50.0, 84.0], [118.0, 84.0]])
    z = small_terrain.elevation(ends[:, 0], ends[:, 1]) + 10.0
    check = verify_path(np.column_stack([ends, z]), small_terrain, cfg)
    assert not check.between_layers and check.min_clearance_m < 0


def test_leaving_the_map_fails(flat_terrain) -> None:
    p = np.column_stack([np.linspace(80, 110, 50), np.full(50, 50.0), np.full(50, 18.0)])
    assert not verify_path(p, flat_terrain).between_layers


def test_a_turn_tighter_than_the_radius_fails(flat_terrain) -> None:
    t = np.linspace(0, np.pi, 400)
    for radius, ok in ((2.0, False), (3.0, True), (4.0, True)):
        p = np.column_stack([50 + radius * np.cos(t), 50 + radius * np.sin(t), np.full_like(t, 18.0)])
        check = verify_path(p, flat_terrain)
        assert check.max_curvature_per_m == pytest.approx(1 / radius, rel=1e-3)
        assert check.within_limits is ok


def test_a_climb_steeper_than_the_limit_fails(flat_terrain) -> None:
    x = np.linspace(10, 15, 50)
    for angle, ok in ((0.7, False), (0.55, True)):
        p = np.column_stack([x, np.full_like(x, 50.0), 16.0 + (x - 10) * np.tan(angle)])
        check = verify_path(p, flat_terrain)
        assert check.max_climb_rad == pytest.approx(angle)
        assert check.within_limits is ok


def test_a_tiny_last_step_is_not_read_as_a_tight_turn(flat_terrain) -> None:
    """A 3 m-radius arc ending with a 0.3 mm step, rounded to the micrometre as in path.json."""
    t = np.arange(0, 1.5, 0.05)
    t = np.append(t, t[-1] + 1e-4)
    p = np.round(np.column_stack([50 + 3 * np.cos(t), 50 + 3 * np.sin(t), np.full_like(t, 18.0)]), 6)
    assert horizontal_curvature(p).max() > 0.34
    check = verify_path(p, flat_terrain)
    assert check.within_limits and check.max_curvature_per_m == pytest.approx(1 / 3, rel=1e-3)


def test_curvature_of_straight_and_repeated_points_is_zero() -> None:
    p = np.array([[0.0, 0, 0], [1, 0, 0], [1, 0, 0], [2, 0, 0]])
    assert np.allclose(horizontal_curvature(p), 0.0)


def _weave(small_terrain, height: float, n: int = 700) -> np.ndarray:
    """A 0.15 m-sampled path over the hills, weaving (turns of about 4 m radius), ``height`` above the ground."""
    s = np.arange(n) * 0.15
    heading = 0.6 + 0.8 * np.sin(s / 5.0)
    xy = np.array([15.0, 15.0]) + np.cumsum(0.15 * np.column_stack([np.cos(heading), np.sin(heading)]), axis=0)
    return np.column_stack([xy, np.asarray(small_terrain.elevation(xy[:, 0], xy[:, 1])) + height])


@pytest.mark.parametrize("height", [9.0, 6.0, -1.0], ids=["in the band", "near its floor", "in the ground"])
@pytest.mark.parametrize("cuts", [[350], [100, 101, 500], [1, 698]])
def test_a_joined_path_checks_as_a_whole(small_terrain, height: float, cuts: list[int]) -> None:
    """The check joined from its stretches' checks is the whole path's, field for field (a rollout's
    steps): the climbs up the hills, which break the limit, located along the whole."""
    cfg = ExpertConfig()
    layers = ElevationLayers.build(small_terrain, cfg.min_clearance_m, cfg.max_clearance_m, cfg.clearance_mode)
    p = _weave(small_terrain, height)
    bounds = [0, *cuts, len(p) - 1]
    parts = [(p[a : b + 1], verify_path(p[a : b + 1], small_terrain, cfg, layers))
             for a, b in zip(bounds[:-1], bounds[1:], strict=True)]
    whole = verify_path(p, small_terrain, cfg, layers)
    assert verify_joined(p, parts, small_terrain, cfg, layers) == whole
    assert (whole.min_clearance_m > 0) is (height > 0) and whole.between_layers is (height == 9.0)
    steep = [f for f in whole.failures if f.kind in ("climb too steep", "descent too steep")]
    assert {f.kind for f in steep} == {"climb too steep", "descent too steep"} and min(f.along_m for f in steep) > 15.0


def test_a_corner_at_a_join_is_a_tight_turn_of_the_whole(flat_terrain) -> None:
    """Two straight stretches, each within the limits alone, meeting at a right angle."""
    cfg = ExpertConfig()
    layers = ElevationLayers.build(flat_terrain, cfg.min_clearance_m, cfg.max_clearance_m, cfg.clearance_mode)
    s = np.arange(0, 20.01, 0.15)
    first = np.column_stack([30 + s, np.full_like(s, 30.0), np.full_like(s, 20.0)])
    second = np.column_stack([np.full_like(s, first[-1, 0]), 30 + s, np.full_like(s, 20.0)])
    p = np.vstack([first, second[1:]])
    parts = [(part, verify_path(part, flat_terrain, cfg, layers)) for part in (first, second)]
    joined = verify_joined(p, parts, flat_terrain, cfg, layers)
    assert all(c.safe for _, c in parts) and not joined.safe
    assert joined == verify_path(p, flat_terrain, cfg, layers) and joined.failures[0].kind == "turn too tight"


def test_parts_that_do_not_join_get_the_whole_checked(small_terrain) -> None:
    cfg = ExpertConfig()
    layers = ElevationLayers.build(small_terrain, cfg.min_clearance_m, cfg.max_clearance_m, cfg.clearance_mode)
    p = _weave(small_terrain, 9.0)
    moved = p[300:].copy()
    moved[0, 2] -= 20.0  # this stretch starts elsewhere: its own check says nothing of the joined path
    parts = [(p[:301], verify_path(p[:301], small_terrain, cfg, layers)),
             (moved, verify_path(moved, small_terrain, cfg, layers))]
    assert verify_joined(p, parts, small_terrain, cfg, layers) == verify_path(p, small_terrain, cfg, layers)


@pytest.fixture()
def terrain_file(tmp_path, small_terrain) -> str:
    path = tmp_path / "hills.npz"
    save_terrain(small_terrain, path)
    return str(path)


def test_cli_writes_a_feasible_path_json(tmp_path, terrain_file, small_terrain) -> None:
    out = tmp_path / "path.json"
    rc = noe.main(["expert", "--terrain", terrain_file, "--start", "20,20", "--goal", "90,40",
                   "--time-s", "2", "--seed", "1", "--out", str(out)])
    doc = json.loads(out.read_text())
    assert rc == 0 and doc["planner"] == "expert" and doc["feasible"] is True
    assert doc["min_clearance_m"] >= 5.0 - 1e-6 and doc["length_m"] >= 72.0
    assert np.allclose(doc["waypoints"][0][:2], [20, 20])
    assert verify_path(np.array(doc["waypoints"]), small_terrain).ok


def test_cli_no_path_within_the_budget_exits_1_with_the_reason(tmp_path, terrain_file, capsys) -> None:
    out = tmp_path / "path.json"
    rc = noe.main(["expert", "--terrain", terrain_file, "--start", "10,10", "--goal", "110,110",
                   "--time-s", "0.0001", "--out", str(out)])
    assert rc == 1
    assert "no path between the layers found within" in json.loads(out.read_text())["reason"]
    assert "no feasible path" in capsys.readouterr().err


@pytest.mark.parametrize("start, goal, message", [
    ("20,20", "90,400", "goal (90.0, 400.0) is outside the map"),
    ("20,20,-3", "90,40", "start z = -3.0 m is under the terrain"),
    ("20,20", "90,40,200", "goal z = 200.0 m is outside the elevation layers"),
    ("20,20", "20.5,20", "nothing to plan"),
])
def test_cli_refuses_at_once_what_no_budget_fixes(tmp_path, terrain_file, capsys, start, goal, message) -> None:
    """Known before planning: one line, exit 2, no path.json, and none of the 30 s budget spent."""
    import time

    t0 = time.monotonic()
    rc = noe.main(["expert", "--terrain", terrain_file, "--start", start, "--goal", goal, "--time-s", "30",
                   "--out", str(tmp_path / "p.json")])
    assert rc == 2 and time.monotonic() - t0 < 10.0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("noe: error: ") and message in err[0], err
    assert not (tmp_path / "p.json").exists()


@pytest.mark.parametrize("flag, value", [("--start", "20,nan"), ("--goal", "90"), ("--time-s", "0"),
                                         ("--seed", "-3")])
def test_cli_bad_input_exits_2_with_one_line(tmp_path, terrain_file, capsys, flag: str, value: str) -> None:
    args = {"--start": "20,20", "--goal": "90,40", "--time-s": "0.5", "--seed": "0"}
    args[flag] = value
    argv = ["expert", "--terrain", terrain_file, "--out", str(tmp_path / "p.json")]
    for k, v in args.items():
        argv += [k, v]
    assert noe.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("noe: error: ")
    assert not (tmp_path / "p.json").exists()
