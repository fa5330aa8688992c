"""Gatekeeper commits: backups verified, candidates refused without one, flights that end on their backup."""

from __future__ import annotations

import math

import numpy as np
import pytest

from models.config import ExpertConfig
from models.expert.verification import verify_path
from models.flight.closed_loop import Candidate, ClosedLoop, FlightSettings, GiveUp, path_proposer
from models.flight.fixed_wing import Wind
from models.flight.gatekeeper import LAYER_MARGIN_M, backup_at, loiter_radius_m
from terrains import ElevationLayers, ElevationMap

EXPERT = ExpertConfig()


@pytest.fixture(scope="module")
def wall() -> ElevationMap:
    """200 m x 100 m of flat ground at 0 m with a 60 m wall from x = 119 m eastwards."""
    z = np.zeros((101, 201), dtype=np.float32)
    z[:, 119:] = 60.0
    return ElevationMap(z, 1.0)


def layers_of(emap: ElevationMap) -> ElevationLayers:
    return ElevationLayers.build(emap, EXPERT.min_clearance_m, EXPERT.max_clearance_m)


def test_a_level_loiter_tangent_to_the_heading(flat_terrain: ElevationMap) -> None:
    layers = layers_of(flat_terrain)
    entry = np.array([50.0, 50.0, 18.0])
    loiter = backup_at(entry, 0.3, flat_terrain, layers, EXPERT)
    assert loiter is not None and loiter.z == 18.0
    assert np.hypot(*(loiter.centre - entry[:2])) == pytest.approx(loiter.radius_m)
    assert loiter.radius_m == pytest.approx(loiter_radius_m(EXPERT, Wind()))
    to_entry = entry[:2] - loiter.centre
    tangent = loiter.direction * np.array([-to_entry[1], to_entry[0]])
    assert math.atan2(tangent[1], tangent[0]) == pytest.approx(0.3)
    path = loiter.positions(EXPERT)
    assert np.allclose(path[0], entry) and np.all(path[:, 2] == 18.0) and verify_path(path, flat_terrain, EXPERT).safe


def test_a_backup_under_the_lower_layer_climbs_out(flat_terrain: ElevationMap) -> None:
    entry = np.array([50.0, 50.0, 13.0])  # 3 m above the ground, under the 5 m layer
    loiter = backup_at(entry, 0.0, flat_terrain, layers_of(flat_terrain), EXPERT)
    assert loiter is not None and loiter.z == pytest.approx(15.0 + LAYER_MARGIN_M, abs=0.01)
    heights = loiter.positions(EXPERT)[:, 2]
    assert heights[0] == 13.0 and heights[-1] == pytest.approx(loiter.z) and np.all(np.diff(heights) >= 0)


def test_wind_grows_the_loiter() -> None:
    assert loiter_radius_m(EXPERT, Wind(east_mps=1.0, gust_mps=0.2)) > 1.5 * loiter_radius_m(EXPERT, Wind())


def test_the_side_that_stays_on_the_map_is_chosen_and_none_in_a_corner(flat_terrain: ElevationMap) -> None:
    layers = layers_of(flat_terrain)
    east_edge = backup_at(np.array([99.0, 50.0, 18.0]), math.pi / 2, flat_terrain, layers, EXPERT)
    assert east_edge is not None and east_edge.direction == 1  # a left turn, westwards
    assert backup_at(np.array([99.5, 99.5, 18.0]), math.pi / 4, flat_terrain, layers, EXPERT) is None


def chunks(path: np.ndarray, ends_x: list[float], expert: ExpertConfig, emap: ElevationMap,
           layers: ElevationLayers):
    """A proposer cutting ``path`` at fixed x (a plan that does not look for a way out)."""
    cuts = [int(np.searchsorted(path[:, 0], x)) for x in ends_x] + [len(path) - 1]

    def propose(index: int, position: np.ndarray, yaw: float) -> Candidate | GiveUp:
        i = int(np.argmin(np.linalg.norm(path - position, axis=1)))
        end = next((c for c in cuts if c > i + 5), None)
        if end is None:
            return GiveUp("no more path")
        stretch = path[i:end + 1]
        return Candidate(stretch, 0.0, end == len(path) - 1, verify_path(stretch, emap, expert, layers))

    return propose


def straight(x0: float, x1: float, y: float, z: float) -> np.ndarray:
    x = np.arange(x0, x1, EXPERT.step_m)
    return np.column_stack([x, np.full_like(x, y), np.full_like(x, z)])


def test_a_stretch_with_no_way_out_is_not_committed_and_the_flight_ends_on_its_backup(wall: ElevationMap) -> None:
    """The stretch ending 2 m short of the wall is safe itself; the baseline flies it and, its next
    plan being through the wall, circles into it; the gatekeeper refuses it and loiters before it."""
    layers = layers_of(wall)
    path = straight(10.0, 190.0, 50.0, 8.0)
    reports = {}
    for gatekeeper in (True, False):
        loop = ClosedLoop(wall, layers, EXPERT, FlightSettings(gatekeeper=gatekeeper))
        reports[gatekeeper] = loop.fly(path[0], 0.0, chunks(path, [57.0, 117.0], EXPERT, wall, layers))
    safe, baseline = reports[True], reports[False]
    assert baseline.strikes == 1 and baseline.reason.startswith("hit the terrain")
    assert safe.strikes == 0 and safe.without_backup_s == 0
    assert "(117." in safe.interventions[0]  # the stretch ending 2 m short of the wall: no way out from there
    assert safe.reason.startswith("loitering: ")
    assert max(p[0] for p in safe.positions) < 110.0
    assert safe.min_clearance_m > 0.5 * EXPERT.min_clearance_m


def test_the_expert_path_flown_to_the_goal_in_wind(flat_terrain: ElevationMap) -> None:
    layers = layers_of(flat_terrain)
    path = straight(10.0, 90.0, 30.0, 18.0)
    wind = Wind(north_mps=1.0, gust_mps=0.2, seed=1)
    loop = ClosedLoop(flat_terrain, layers, EXPERT, FlightSettings(wind=wind, pose_noise_m=0.2))
    report = loop.fly(path[0], 0.0, path_proposer(path, flat_terrain, layers, EXPERT, wind, 30.0))
    assert report.reached_goal and report.reason == "reached goal"
    assert report.without_backup_s == 0 and report.strikes == 0 and report.interventions == []
    assert 0 < report.cross_track_percentile(95) < 1.0
    assert report.time_s == pytest.approx(80.0 / EXPERT.cruise_speed_mps, rel=0.15)


def test_no_backup_at_the_start_means_no_take_off(flat_terrain: ElevationMap) -> None:
    loop = ClosedLoop(flat_terrain, layers_of(flat_terrain), EXPERT)
    report = loop.fly(np.array([99.5, 99.5, 18.0]), math.pi / 4, lambda *a: GiveUp("unused"))
    assert report.reason.startswith("no verified backup at the start") and report.time_s == 0
