"""Vehicle profiles: the built-ins, TOML files, every contradiction refused, and the expert they imply."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

import noe
from models.config import PRESETS, ExpertConfig
from models.expert.planner import ExpertPlanner
from models.expert.verification import verify_path
from models.path import Waypoint
from models.vehicle import (
    BUILTIN,
    FIXED_WING,
    PAPER,
    SHIPPED_DIR,
    VehicleError,
    VehicleProfile,
    expert_config_for,
    length_scale,
    load_vehicle,
    scaled_terrain,
    training_config_for,
    training_world,
    true_size_expert,
    world_of,
    world_scale,
)
from terrains import Refusal, generate_terrain, save_terrain

FIELDS = dict(name="glider", turn_radius_m=40.0, max_climb_rad=0.1, max_descent_rad=0.3, cruise_speed_mps=12.0,
              min_clearance_m=30.0, max_clearance_m=100.0, horizon_m=1200.0)


def _toml(values: dict) -> str:
    return "".join(f"{k} = {json.dumps(v)}\n" for k, v in values.items())


def test_paper_is_the_seed_papers_vehicle_and_changes_nothing() -> None:
    assert (PAPER.turn_radius_m, PAPER.max_climb_rad, PAPER.max_descent_rad, PAPER.cruise_speed_mps,
            PAPER.min_clearance_m, PAPER.max_clearance_m) == (3.0, 0.6, 0.6, 5.0, 5.0, 15.0)
    assert (PAPER.horizon_m, PAPER.camera_tilt_deg, PAPER.camera_fov_deg) == (100.0, 30.0, 90.0)
    assert expert_config_for(PAPER) == ExpertConfig()
    for preset in PRESETS.values():
        assert expert_config_for(PAPER, preset.expert) == preset.expert


def test_fixed_wing_scales_the_search_with_its_turn_radius() -> None:
    cfg = expert_config_for(FIXED_WING, ExpertConfig(time_budget_s=30.0))
    k = length_scale(FIXED_WING, ExpertConfig())
    assert k == pytest.approx(66.67 / 3)
    assert (cfg.vehicle, cfg.turn_radius_m, cfg.max_climb_rad, cfg.descent_limit_rad, cfg.cruise_speed_mps,
            cfg.min_clearance_m, cfg.max_clearance_m) == ("fixed-wing", 66.67, 0.15, 0.15, 15.0, 50.0, 120.0)
    assert cfg.range_m == pytest.approx(300 * 7 * 0.25) and cfg.search_margin_m == pytest.approx(60 * k)
    assert cfg.goal_tolerance_m == pytest.approx(2 * k) and cfg.max_check_step_m == pytest.approx(k)
    assert cfg.step_m == pytest.approx(0.15 * k) and cfg.time_budget_s == 30.0
    back = expert_config_for(PAPER, cfg)  # scaling is relative to the base's vehicle
    assert back.range_m == pytest.approx(300) and back.step_m == pytest.approx(0.15)


def test_a_scaled_copy_of_the_paper_vehicle_gets_the_papers_search_scaled() -> None:
    k = 20.0
    copy = VehicleProfile(name="paper-x20", turn_radius_m=3 * k, max_climb_rad=0.6, max_descent_rad=0.6,
                          cruise_speed_mps=9.0, min_clearance_m=5 * k, max_clearance_m=15 * k, horizon_m=100 * k)
    cfg, paper = expert_config_for(copy), ExpertConfig()
    for name in ("range_m", "max_check_step_m", "search_margin_m", "goal_tolerance_m", "step_m"):
        assert getattr(cfg, name) == pytest.approx(k * getattr(paper, name)), name


def test_an_asymmetric_profile_plans_with_the_smaller_angle_and_keeps_both() -> None:
    cfg = expert_config_for(VehicleProfile(**FIELDS))
    assert (cfg.max_climb_rad, cfg.max_descent_rad, cfg.owen_climb_rad) == (0.1, 0.3, 0.1)
    assert expert_config_for(FIXED_WING).max_descent_rad is None  # symmetric: as before profiles


def test_the_independent_check_judges_climbs_and_descents_each_by_its_own_limit(flat_terrain) -> None:
    cfg = expert_config_for(replace(VehicleProfile(**FIELDS), min_clearance_m=1.0, max_clearance_m=60.0))
    x = np.linspace(10, 40, 60)
    for angle, ok in ((-0.25, True), (-0.35, False), (0.08, True), (0.15, False)):
        p = np.column_stack([x, np.full_like(x, 50.0), 40.0 + (x - 10) * math.tan(angle)])
        check = verify_path(p, flat_terrain, cfg)
        assert check.within_limits is ok, angle
        if not ok:
            kind = "descent too steep" if angle < 0 else "climb too steep"
            assert check.failures[0].kind == kind and check.unsafe_reason().startswith(kind)


def test_builtins_by_name_and_an_unknown_name_lists_them() -> None:
    assert load_vehicle("paper") is PAPER and load_vehicle("fixed-wing") is FIXED_WING
    assert set(BUILTIN) == {"paper", "fixed-wing"}
    with pytest.raises(VehicleError, match=r"unknown vehicle 'cessna': use one of paper, fixed-wing, paper-x22 or a "
                                           r"profile \.toml file"):
        load_vehicle("cessna")


def test_the_shipped_paper_x22_is_the_papers_world_at_the_fixed_wings_turn_radius() -> None:
    """By name and by path: every length the paper's times 66.67 / 3, so the policies fly it scaled."""
    profile = load_vehicle("paper-x22")
    assert profile == load_vehicle(SHIPPED_DIR / "paper-x22.toml") and profile.name == "paper-x22"
    assert world_scale(PAPER, profile) == pytest.approx(FIXED_WING.turn_radius_m / PAPER.turn_radius_m)
    assert (profile.min_clearance_m, profile.max_clearance_m) == pytest.approx((111.1167, 333.35), abs=1e-3)
    assert isinstance(world_scale(profile, FIXED_WING), Refusal)  # the real fixed-wing is no copy of it


def test_a_toml_profile_loads_with_the_papers_cameras_by_default(tmp_path) -> None:
    path = tmp_path / "glider.toml"
    path.write_text("# a slow glider\n" + _toml({**FIELDS, "turn_radius_m": 40}))  # an integer is a number too
    profile = load_vehicle(path)
    assert profile == VehicleProfile(**FIELDS) and isinstance(profile.turn_radius_m, float)
    assert (profile.camera_tilt_deg, profile.camera_fov_deg) == (30.0, 90.0)
    path.write_text(_toml({**FIELDS, "camera_tilt_deg": 45.0, "camera_fov_deg": 70.0}))
    assert load_vehicle(str(path)).camera_tilt_deg == 45.0


@pytest.mark.parametrize("change, field", [
    ({"turn_radius_m": -3.0}, "turn_radius_m"),
    ({"turn_radius_m": float("nan")}, "turn_radius_m"),
    ({"max_climb_rad": 2.0}, "max_climb_rad"),
    ({"max_descent_rad": 0.0}, "max_descent_rad"),
    ({"cruise_speed_mps": float("inf")}, "cruise_speed_mps"),
    ({"min_clearance_m": 120.0}, "max_clearance_m"),
    ({"min_clearance_m": -1.0}, "min_clearance_m"),
    ({"horizon_m": 0.0}, "horizon_m"),
    ({"camera_tilt_deg": 120.0}, "camera_tilt_deg"),
    ({"camera_fov_deg": float("nan")}, "camera_fov_deg"),
    ({"turn_radius_m": "3"}, "turn_radius_m"),
    ({"max_climb_rad": True}, "max_climb_rad"),
    ({"name": ""}, "name"),
])
def test_a_profile_that_contradicts_itself_is_one_line_naming_the_field(change: dict, field: str) -> None:
    with pytest.raises(VehicleError, match=rf"VehicleProfile\.{field} ") as err:
        VehicleProfile(**{**FIELDS, **change})
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("text, message", [
    (_toml({**FIELDS, "wingspan_m": 2.0}), "unknown keys wingspan_m"),
    (_toml({k: v for k, v in FIELDS.items() if k != "horizon_m"}), "missing keys horizon_m"),
    ("name = 'x'\nturn_radius_m = \n", "is not valid TOML"),
    (_toml({**FIELDS, "max_climb_rad": 2.0}), r"VehicleProfile\.max_climb_rad must be in \(0, pi/2\)"),
    (_toml({**FIELDS, "name": "paper"}), "name 'paper' is a built-in profile's"),
])
def test_a_broken_profile_file_is_one_line_naming_the_file(tmp_path, text: str, message: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(VehicleError, match=message) as err:
        load_vehicle(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_a_missing_profile_file_is_one_line(tmp_path) -> None:
    with pytest.raises(VehicleError, match="cannot be read"):
        load_vehicle(tmp_path / "absent.toml")


@pytest.fixture(scope="module")
def true_size_terrain():
    """6 km of hills on a 30 m grid, 240 m of relief: the fixed-wing's kind of country, small."""
    return generate_terrain(seed=3, size_m=6000.0, relief_m=240.0, resolution_m=30.0, feature_m=1500.0)


def test_the_fixed_wing_expert_plans_kilometres_within_its_limits(true_size_terrain) -> None:
    cfg = expert_config_for(FIXED_WING)
    planner = ExpertPlanner(true_size_terrain, cfg)
    path = planner.plan(Waypoint(1500.0, 1500.0), Waypoint(4200.0, 3600.0), time_s=60.0, seed=1, iterations=1500)
    check = verify_path(path.positions, true_size_terrain, cfg)
    assert path.feasible and check.ok, path.reason
    assert 1 / check.max_curvature_per_m >= 66.67 * 0.98 and check.max_climb_rad <= 0.15 + 2e-3
    assert check.min_clearance_m >= 50.0 - 1e-6
    assert np.linalg.norm(np.diff(path.positions, axis=0), axis=1).max() <= cfg.step_m + 1e-6
    assert path.metrics(true_size_terrain).length_m >= math.hypot(2700.0, 2100.0)


def test_noe_expert_takes_a_vehicle_and_refuses_an_unknown_one(tmp_path, true_size_terrain, capsys) -> None:
    terrain = tmp_path / "true.npz"
    save_terrain(true_size_terrain, terrain)
    out = tmp_path / "path.json"
    args = ["expert", "--terrain", str(terrain), "--start", "1500,1500", "--goal", "4200,3600", "--time-s", "3",
            "--out", str(out)]
    assert noe.main([*args, "--vehicle", "fixed-wing"]) == 0
    doc = json.loads(out.read_text())
    assert doc["feasible"] and doc["min_clearance_m"] >= 50.0 - 1e-6
    assert noe.main([*args, "--vehicle", "cessna"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err == "noe: error: unknown vehicle 'cessna': use one of paper, fixed-wing, paper-x22 or a profile .toml file"


def test_noe_evaluate_refuses_policies_for_a_vehicle_that_is_not_their_world_scaled(tmp_path, true_size_terrain,
                                                                                    capsys) -> None:
    terrain = tmp_path / "true.npz"
    save_terrain(true_size_terrain, terrain)
    rc = noe.main(["evaluate", "--terrain", str(terrain), "--policy", "ours=models/checkpoints/ours.pt",
                   "--vehicle", "fixed-wing", "--out", str(tmp_path / "eval")])
    assert rc == 2 and not (tmp_path / "eval").exists()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(
        "noe: error: policy 'ours' cannot fly vehicle 'fixed-wing': vehicle 'fixed-wing' is not the policy's world "
        "'paper' scaled: turn radius x22.2 but min_clearance_m 50 against 5 x22.2"), err
    assert err[0].endswith("; evaluate the expert alone (no --policy) or give checkpoints trained for it")


def test_a_checkpoints_world_is_read_from_its_configuration() -> None:
    for preset in PRESETS.values():  # the shipped checkpoints' configurations: the paper's world
        assert training_world(preset) == PAPER


def test_a_vehicle_that_is_the_world_scaled_gets_its_scale_and_any_other_is_refused_with_the_reason() -> None:
    k = 22.5
    copy = replace(PAPER, name="paper-x22.5", turn_radius_m=3 * k, min_clearance_m=5 * k, max_clearance_m=15 * k,
                   horizon_m=100 * k, cruise_speed_mps=17.0)  # speed is free: time scales too
    assert world_scale(PAPER, copy) == pytest.approx(k) and world_scale(PAPER, PAPER) == 1.0
    refused = world_scale(PAPER, FIXED_WING)
    assert isinstance(refused, Refusal)
    assert refused.reason.startswith("vehicle 'fixed-wing' is not the policy's world 'paper' scaled: turn radius x22.2 "
                                     "but min_clearance_m 50 against 5 x22.2")
    assert "max_climb_rad 0.15 against 0.6" in refused.reason
    tilted = world_scale(PAPER, replace(copy, camera_tilt_deg=45.0))
    assert isinstance(tilted, Refusal) and "camera_tilt_deg 45 against 30" in tilted.reason


def test_a_scaled_terrain_divides_every_length() -> None:
    emap = generate_terrain(seed=3, size_m=200.0, relief_m=20.0, resolution_m=2.0)
    small = scaled_terrain(emap, 20.0)
    assert small.resolution_m == 0.1 and small.size_m == (10.0, 10.0) and small.shape == emap.shape
    assert np.allclose(small.elevations * 20.0, emap.elevations, atol=1e-4)


def test_a_profiles_policies_train_in_its_world_scaled_down_to_the_papers_turn_radius() -> None:
    """The fixed-wing's world: its band, climb and horizon divided by k = 22.2, the preset's every other
    length kept; its checkpoint names the profile and k and flies the fixed-wing at k."""
    lite = PRESETS["lite"]
    assert training_config_for(PAPER, lite) == lite  # the paper's own vehicle: nothing changes
    world, k = world_of(FIXED_WING, lite.expert)
    assert k == pytest.approx(66.67 / 3) and world.name == "fixed-wing/22.22" and world.turn_radius_m == pytest.approx(3)
    config = training_config_for(FIXED_WING, lite)
    expert = config.expert
    assert (expert.vehicle, expert.vehicle_scale) == ("fixed-wing", pytest.approx(k))
    assert (expert.min_clearance_m * k, expert.max_clearance_m * k) == (pytest.approx(50), pytest.approx(120))
    assert expert.max_climb_rad == 0.15 and expert.turn_radius_m == pytest.approx(3)
    assert config.data.spacing_m * config.data.n_waypoints * k == pytest.approx(2000)
    assert (config.data.min_pair_distance_m, config.train, config.policy) == (lite.data.min_pair_distance_m,
                                                                             lite.train, lite.policy)
    trained = training_world(config)
    assert trained.name == "fixed-wing/22.22" and world_scale(trained, FIXED_WING) == pytest.approx(k)
    assert isinstance(world_scale(trained, PAPER), Refusal)  # the paper's vehicle is not its world scaled
    # the expert at true size is the fixed-wing's, the same whether built from the paper's or the world's
    at_true_size, direct = true_size_expert(expert), expert_config_for(FIXED_WING, lite.expert)
    assert at_true_size.time_step_s == pytest.approx(direct.time_step_s)  # the last bit of k's rounding
    assert replace(at_true_size, time_step_s=direct.time_step_s) == direct
    assert true_size_expert(lite.expert) is lite.expert
    with pytest.raises(VehicleError, match="unknown vehicle 'glider'"):
        true_size_expert(replace(expert, vehicle="glider"))  # a profile file's world needs its profile
    glider = VehicleProfile(**FIELDS)
    assert true_size_expert(training_config_for(glider, lite).expert, [glider]).turn_radius_m == 40.0
