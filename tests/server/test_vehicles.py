"""Requests that name a vehicle: its limits for the expert and the check, a scaled world for the
policies when the vehicle is theirs scaled, a refusal naming what differs when it is not."""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import msgspec
import numpy as np
import pytest

from models.expert.verification import verify_path
from models.vehicle import PAPER, expert_config_for
from server.errors import RequestError
from server.flight import FlightManager
from server.messages import FlightRequest, GoalPoint, PlanRequest, StartPose, VehiclePlan, VehiclePose
from server.session import ServiceOptions
from terrains import ElevationMap

K = 20.0
COPY = replace(PAPER, name="paper-x20", turn_radius_m=3 * K, min_clearance_m=5 * K, max_clearance_m=15 * K,
               horizon_m=100 * K, cruise_speed_mps=15.0)
"""The paper vehicle 20 times larger (its speed is free: time scales too)."""


@pytest.fixture(scope="module")
def true_size(small_terrain: ElevationMap) -> ElevationMap:
    """The small hills 20 times larger: 2.4 km on a 20 m grid."""
    return ElevationMap(small_terrain.elevations * np.float32(K), small_terrain.resolution_m * K)


@pytest.fixture(scope="module")
def big_service(true_size: ElevationMap, checkpoints: dict[str, Path]):
    from server.service import PlanningService

    with PlanningService(true_size, policies=checkpoints, vehicles=[COPY],
                         options=ServiceOptions(policy_workers=2, render_workers=1)) as svc:
        yield svc


def request(planner: str, start: tuple[float, float], goal: tuple[float, float], **fields) -> PlanRequest:
    return PlanRequest(planner, StartPose(*start), GoalPoint(*goal), **fields)


def test_health_lists_the_vehicles_and_a_plain_request_is_the_papers(big_service) -> None:
    assert big_service.health().vehicles == ["paper", "fixed-wing", "paper-x20"]
    reply = big_service.plan(request("ours", (400.0, 400.0), (1800.0, 1400.0), mode="single"))
    assert reply.vehicle == "paper" and reply.policy_scale is None


def test_a_policy_flies_a_scaled_copy_of_its_world_in_that_worlds_frame(big_service, service) -> None:
    """The same untrained policy on the small hills, and on them 20 times larger for the vehicle 20 times
    larger: the same plan, 20 times larger."""
    small = service.plan(request("ours", (20.0, 20.0), (90.0, 70.0), mode="single", guard="none"))
    big = big_service.plan(request("ours", (400.0, 400.0), (1800.0, 1400.0), mode="single", guard="none",
                                   vehicle="paper-x20"))
    assert big.vehicle == "paper-x20" and big.policy_scale == pytest.approx(K)
    assert np.allclose(big.waypoints, K * np.asarray(small.waypoints), atol=0.05)  # 2 mm measured
    assert np.allclose(big.modes, K * np.asarray(small.modes), atol=0.05)
    assert "in the policy's frame" in big.reason or not small.reason
    unscaled = big_service.plan(request("ours", (400.0, 400.0), (1800.0, 1400.0), mode="single", guard="none"))
    assert not np.allclose(unscaled.waypoints, big.waypoints, atol=10.0)  # the paper vehicle there: another plan


def test_a_scaled_rollout_is_checked_at_true_scale_against_the_vehicles_own_limits(big_service, true_size) -> None:
    reply = big_service.plan(request("ours", (400.0, 400.0), (1800.0, 1400.0), vehicle="paper-x20", timeout_s=60))
    assert reply.policy_scale == pytest.approx(K) and len(reply.waypoints) > 2
    check = verify_path(np.asarray(reply.waypoints), true_size, big_service.vehicles.world("paper-x20").expert)
    assert reply.feasible == (check.safe and reply.reached_goal)
    assert check.curvature_limit_per_m == pytest.approx(1 / (3 * K))


def test_the_expert_plans_for_the_vehicle_named(big_service, true_size) -> None:
    reply = big_service.plan(request("expert", (400.0, 400.0), (1800.0, 1400.0), vehicle="paper-x20", timeout_s=3))
    assert reply.vehicle == "paper-x20" and reply.policy_scale is None and reply.feasible, reply.reason
    check = verify_path(np.asarray(reply.waypoints), true_size, expert_config_for(COPY))
    assert check.ok and reply.min_clearance_m >= 5 * K - 1e-6


@pytest.mark.parametrize("planner, vehicle, message", [
    ("ours", "fixed-wing", "ours cannot fly vehicle 'fixed-wing': vehicle 'fixed-wing' is not the policy's world "
                           "'paper' scaled: turn radius x22.2 but min_clearance_m 50 against 5 x22.2"),
    ("expert", "cessna", "unknown vehicle 'cessna': use paper, fixed-wing or paper-x20"),
    ("bc", "cessna", "unknown vehicle 'cessna'"),
])
def test_a_vehicle_a_planner_cannot_fly_is_a_400_saying_why(big_service, planner, vehicle, message) -> None:
    with pytest.raises(RequestError, match=message) as err:
        big_service.plan(request(planner, (400.0, 400.0), (1800.0, 1400.0), vehicle=vehicle))
    assert err.value.status == 400


def test_a_served_policy_flies_a_scaled_copy_at_true_size_to_its_goal_safe(big_service, true_size) -> None:
    """Each plan step goes through the paper's world at 1/20 (the small hills); the flight — the vehicle
    model, the checks, the tube, the backup loiters — stays at true size with the copy's own limits."""
    poses: list[VehiclePose] = []
    plans: list[VehiclePlan] = []
    flights = FlightManager(big_service, lambda suffix, m: (poses if suffix.endswith("/pose") else plans).append(m))
    try:
        fly = FlightRequest("ours", StartPose(400.0, 400.0), GoalPoint(1800.0, 1800.0), vehicle="paper-x20",
                            time_scale=100.0, rate_hz=2.0)
        flights.start(fly)
        deadline = time.monotonic() + 120.0
        while not (poses and poses[-1].done) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert poses and poses[-1].done and poses[-1].reason == "reached goal", poses[-1].reason if poses else None
        track = np.asarray([p.position for p in poses])
        assert np.hypot(*(track[-1, :2] - (1800.0, 1800.0))) < 2.0 * K  # the copy's goal tolerance
        agl = track[:, 2] - np.asarray(true_size.elevation(track[:, 0], track[:, 1]))
        assert agl.min() > 3.5 * K  # the band's floor of 100 m, less the tracking error
        assert all(p.backup is not None and p.backup.radius_m >= 3 * K for p in poses[:-1])  # its own loiters
        assert len(plans) >= 2 and all(p.plan.vehicle == "paper-x20" and p.plan.policy_scale == pytest.approx(K)
                                       and p.plan.feasible for p in plans)
        assert verify_path(track, true_size).min_clearance_m > 0
        with pytest.raises(RequestError, match="ours cannot fly vehicle 'fixed-wing': vehicle 'fixed-wing' is not"):
            flights.start(msgspec.structs.replace(fly, vehicle="fixed-wing"))
        assert flights.start(msgspec.structs.replace(fly, planner="expert", vehicle="fixed-wing", rate_hz=1.0))
    finally:
        flights.close()


def test_the_known_vehicles_are_the_built_ins_and_those_loaded_and_must_agree(small_terrain) -> None:
    from models.config import ExpertConfig
    from server.vehicles import Vehicles
    from terrains import ElevationLayers, NoeError

    layers = ElevationLayers.build(small_terrain)
    with pytest.raises(NoeError, match="two vehicle profiles are named 'paper-x20'"):
        Vehicles(small_terrain, ExpertConfig(), layers, [COPY, replace(COPY, horizon_m=50.0)])
    with pytest.raises(NoeError, match=r"the expert configuration is for vehicle 'glider': load its profile"):
        Vehicles(small_terrain, ExpertConfig(vehicle="glider"), layers)
    vehicles = Vehicles(small_terrain, ExpertConfig(), layers, [COPY])
    assert vehicles.world("paper").layers is layers and vehicles.world("paper-x20") is vehicles.world("paper-x20")


def test_serve_settings_name_profile_files(tmp_path) -> None:
    from server.session import load_settings

    config = tmp_path / "serve.toml"
    config.write_text('[planners]\nvehicles = ["glider.toml"]\n')
    assert load_settings(config).vehicles == ("glider.toml",)
    assert load_settings(config, vehicles=("a.toml", "b.toml")).vehicles == ("a.toml", "b.toml")


def test_policies_trained_in_a_profiles_world_serve_that_profile_at_true_size(small_terrain, tmp_path) -> None:
    """Checkpoints of ``noe reproduce --vehicle fixed-wing`` (its world scaled down 22.2 times): the server's
    expert is the fixed-wing's at true size and a request for the fixed-wing is flown through that world."""
    import torch

    from models.config import PRESETS
    from models.policy.checkpoint import save_untrained_checkpoint
    from models.vehicle import FIXED_WING, scaled_terrain, training_config_for
    from server.service import PlanningService
    from terrains import terrain_id

    config = training_config_for(FIXED_WING, PRESETS["lite"])
    k = config.expert.vehicle_scale
    true_size = ElevationMap(small_terrain.elevations * np.float32(k), small_terrain.resolution_m * k)
    torch.manual_seed(0)
    ours = save_untrained_checkpoint(tmp_path / "ours.pt", config, "ours", terrain_id(scaled_terrain(true_size, k)))
    with PlanningService(true_size, policies={"ours": ours},
                         options=ServiceOptions(policy_workers=1, render_workers=1)) as svc:
        assert svc.expert_config == expert_config_for(FIXED_WING, config.expert)
        assert svc.expert_config.turn_radius_m == 66.67 and svc.health().vehicles == ["paper", "fixed-wing"]
        reply = svc.plan(request("ours", (450.0, 450.0), (2000.0, 1550.0), mode="single", guard="none",
                                 vehicle="fixed-wing"))
        assert reply.vehicle == "fixed-wing" and reply.policy_scale == pytest.approx(k)
        assert len(reply.waypoints) == config.data.n_waypoints + 1  # the start, then the policy's waypoints
        with pytest.raises(RequestError, match="ours cannot fly vehicle 'paper': vehicle 'paper' is not the "
                                               "policy's world 'fixed-wing/22.22' scaled"):
            svc.plan(request("ours", (450.0, 450.0), (2000.0, 1550.0)))  # a request's vehicle is the paper's by default


@pytest.fixture(scope="module")
def fixed_wing_folder(tmp_path_factory: pytest.TempPathFactory, small_terrain: ElevationMap) -> Path:
    """A folder as ``noe reproduce --vehicle fixed-wing`` ships one beside the paper pair: an untrained
    ``ours`` of the fixed-wing's world scaled down 22.2 times."""
    import torch

    from models.config import PRESETS
    from models.policy.checkpoint import save_untrained_checkpoint
    from models.vehicle import FIXED_WING, training_config_for
    from terrains import terrain_id

    folder = tmp_path_factory.mktemp("fixed-wing")
    torch.manual_seed(0)
    save_untrained_checkpoint(folder / "ours.pt", training_config_for(FIXED_WING, PRESETS["lite"]), "ours",
                              terrain_id(small_terrain))
    return folder


GLIDER = replace(PAPER, name="glider", max_climb_rad=0.3)
"""A vehicle neither pair flies: the paper's, climbing half as steeply."""


@pytest.fixture(scope="module")
def two_pairs(small_terrain: ElevationMap, checkpoints: dict[str, Path], fixed_wing_folder: Path):
    """The paper pair and the fixed-wing folder's ``ours`` on the small hills at the fixed-wing's true size."""
    from models.vehicle import FIXED_WING, load_vehicle
    from server.service import PlanningService

    k = FIXED_WING.turn_radius_m / PAPER.turn_radius_m
    true_size = ElevationMap(small_terrain.elevations * np.float32(k), small_terrain.resolution_m * k)
    with PlanningService(true_size, policies=checkpoints, policy_folders=[fixed_wing_folder],
                         vehicles=[load_vehicle("paper-x22"), GLIDER],
                         options=ServiceOptions(policy_workers=1, render_workers=1)) as svc:
        yield svc


FAR = (450.0, 450.0), (2000.0, 1550.0)
"""A start and goal on the hills at the fixed-wing's size, 1.9 km apart."""


def test_one_server_flies_each_vehicle_with_the_pair_trained_for_it_else_one_that_scales(two_pairs, service) -> None:
    """``ours`` for the paper vehicle is the paper pair on the true terrain; for the paper's x22 copy the
    paper pair through its world (the same plan as on the small hills, 22.2 times larger); for the
    fixed-wing the fixed-wing pair through its own world, at the same k but another plan."""
    assert two_pairs.planners == ["expert", "bc", "ours"] and two_pairs.health().missing == {}
    (start, goal), k = FAR, 66.67 / 3
    paper = two_pairs.plan(request("ours", start, goal, mode="single", guard="none"))
    assert paper.vehicle == "paper" and paper.policy_scale is None
    assert paper.length_m < 150.0  # the paper's 100 m horizon, at its own size
    small = service.plan(request("ours", tuple(np.divide(start, k)), tuple(np.divide(goal, k)), mode="single",
                                 guard="none"))
    copy = two_pairs.plan(request("ours", start, goal, mode="single", guard="none", vehicle="paper-x22"))
    assert copy.vehicle == "paper-x22" and copy.policy_scale == pytest.approx(k)
    assert np.allclose(copy.waypoints, k * np.asarray(small.waypoints), atol=0.05)
    own = two_pairs.plan(request("ours", start, goal, mode="single", guard="none", vehicle="fixed-wing"))
    assert own.vehicle == "fixed-wing" and own.policy_scale == pytest.approx(k)
    assert not np.allclose(own.waypoints, copy.waypoints, atol=10.0)
    assert two_pairs.plan(request("bc", start, goal, mode="single", vehicle="paper-x22")).policy_scale == \
        pytest.approx(k)


@pytest.mark.parametrize("planner, vehicle, message", [
    ("bc", "fixed-wing", "bc cannot fly vehicle 'fixed-wing': vehicle 'fixed-wing' is not the policy's world 'paper' "
                         "scaled: turn radius x22.2 but min_clearance_m 50 against 5 x22.2, [^;]*; the expert can$"),
    ("ours", "glider", "ours cannot fly vehicle 'glider': vehicle 'glider' is not the policy's world 'paper' scaled: "
                       "turn radius x1 but max_climb_rad 0.3 against 0.6; vehicle 'glider' is not the policy's world "
                       "'fixed-wing/22.22' scaled: turn radius x1 but min_clearance_m 5 against 2.24989 x1, .*; the expert can$"),
])
def test_a_vehicle_no_pair_flies_is_a_400_saying_what_differs_for_each(two_pairs, planner, vehicle, message) -> None:
    with pytest.raises(RequestError, match=message) as err:
        two_pairs.plan(request(planner, *FAR, vehicle=vehicle))
    assert err.value.status == 400


def test_a_flight_flies_the_pair_a_plan_request_would_get(two_pairs) -> None:
    """The fixed-wing's flight plans each step with the fixed-wing pair (the paper pair cannot fly it)."""
    plans: list[VehiclePlan] = []
    flights = FlightManager(two_pairs, lambda suffix, m: plans.append(m) if suffix.endswith("/plan") else None)
    try:
        flights.start(FlightRequest("ours", StartPose(*FAR[0]), GoalPoint(*FAR[1]), vehicle="fixed-wing",
                                    time_scale=100.0, rate_hz=1.0))
        deadline = time.monotonic() + 60.0
        while not plans and time.monotonic() < deadline:
            time.sleep(0.05)
        assert plans and plans[0].plan.vehicle == "fixed-wing" and plans[0].plan.policy_scale == pytest.approx(66.67 / 3)
    finally:
        flights.close()


def test_the_pair_trained_for_a_vehicle_comes_first_then_the_first_that_scales(checkpoints, tmp_path) -> None:
    """A pair trained for the paper's x20 copy (its world: the paper's, named for the copy) against the
    paper pair: each vehicle gets the pair trained for it wherever it stands, another the first that scales."""
    from models.config import PRESETS
    from models.policy.checkpoint import save_untrained_checkpoint
    from models.policy.inference import PolicyPlanner
    from models.vehicle import load_vehicle, training_config_for
    from server.vehicles import PolicyPair, policy_choice

    config = training_config_for(COPY, PRESETS["lite"])
    copy_ours = save_untrained_checkpoint(tmp_path / "ours.pt", config, "ours", "t")
    paper = PolicyPair({"ours": PolicyPlanner.load(checkpoints["ours"], backend="torch")})
    for_copy = PolicyPair({"ours": PolicyPlanner.load(copy_ours, backend="torch")})
    assert for_copy.worlds["ours"].name == "paper-x20/20"
    for pairs in ([paper, for_copy], [for_copy, paper]):
        assert policy_choice("ours", pairs, COPY) == (for_copy, pytest.approx(K))
        assert policy_choice("ours", pairs, PAPER) == (paper, pytest.approx(1.0))
    x22 = load_vehicle("paper-x22")
    assert policy_choice("ours", [for_copy, paper], x22)[0] is for_copy  # trained for neither: the first
    assert policy_choice("ours", [paper, for_copy], x22)[0] is paper


def test_a_policies_folder_that_is_missing_empty_or_broken_stops_the_server_at_start(
        small_terrain, checkpoints, tmp_path) -> None:
    from server.policy_runner import load_folder, vehicle_folders
    from server.service import PlanningService
    from terrains import NoeError

    broken, swapped, empty = tmp_path / "broken", tmp_path / "swapped", tmp_path / "empty"
    for folder in (broken, swapped, empty):
        folder.mkdir()
    (broken / "ours.pt").write_bytes(b"not a checkpoint")
    (swapped / "ours.pt").write_bytes(checkpoints["bc"].read_bytes())
    with pytest.raises(NoeError, match=f"^policies folder {tmp_path}/gone: no such folder$"):
        PlanningService(small_terrain, policies=checkpoints, policy_folders=[tmp_path / "gone"])
    with pytest.raises(NoeError, match=f"^policies folder {broken}: checkpoint {broken}/ours.pt refused: "):
        load_folder(broken, "onnx")
    with pytest.raises(NoeError, match=f"checkpoint {swapped}/ours.pt was trained as 'bc', not 'ours'$"):
        load_folder(swapped, "torch")
    with pytest.raises(NoeError, match=f"^policies folder {empty} holds none of ours.pt, ours.onnx, bc.pt, bc.onnx$"):
        load_folder(empty, "onnx")
    assert vehicle_folders(tmp_path) == [broken, swapped]  # what noe serve finds in models/checkpoints/
    assert vehicle_folders(tmp_path / "gone") == []


def test_serve_settings_name_policy_folders(tmp_path) -> None:
    from server.session import load_settings

    config = tmp_path / "serve.toml"
    config.write_text('[planners]\npolicies = ["runs/fw"]\n')
    assert load_settings(config).policies == ("runs/fw",)
    assert load_settings(config, policies=("a", "b")).policies == ("a", "b")


def test_a_policies_folder_flies_its_onboard_guard_with_its_own_calibration(small_terrain, fixed_wing_folder,
                                                                           tmp_path) -> None:
    """A pair's ``onboard_calibration.json`` beside its checkpoints is the margin its rollouts fly
    with (the shipped one without it); a broken one stops the server at start, in one line."""
    import json
    import shutil

    from models.flight import calibration_beside
    from models.flight.calibration import shipped_calibration
    from server.policy_runner import PolicyRunner, load_folder
    from terrains import ElevationLayers, NoeError

    folder = tmp_path / "own"
    shutil.copytree(fixed_wing_folder, folder)
    policies = load_folder(folder, "torch")
    assert calibration_beside(policies["ours"].loaded_from) == shipped_calibration()
    own = shipped_calibration().to_json() | {"k_sigma": 2.5, "source": "this pair's own"}
    (folder / "onboard_calibration.json").write_text(json.dumps(own))
    policies = load_folder(folder, "torch")
    expert = policies["ours"].config.expert
    layers = ElevationLayers.build(small_terrain, expert.min_clearance_m, expert.max_clearance_m, expert.clearance_mode)
    runner = PolicyRunner(small_terrain, policies, expert, layers, lod_pixels=1.0, render_workers=0,
                          render_threads=None, policy_workers=1)
    try:
        rollout = runner.rollout("ours", "onboard")
        assert rollout.calibration.source == "this pair's own" and rollout.guard.k_sigma == 2.5
        assert rollout.new_memory().calibration is rollout.calibration
    finally:
        runner.close()
    (folder / "onboard_calibration.json").write_text("{broken")
    with pytest.raises(NoeError, match=f"^policies folder {folder}: onboard calibration {folder}/onboard_calibration"
                                       r"\.json is unreadable: "):
        load_folder(folder, "torch")
