"""The expert's exposure term: it is really optimised, and it costs what the samples say."""

from __future__ import annotations

import numpy as np
import pytest

from models.config import ExpertConfig
from models.expert.exposure_cost import ExposureFloor
from models.expert.objective import noe_path_cost
from models.expert.planner import ExpertPlanner
from models.path import Waypoint
from terrains import ElevationMap, NoeError, Observer, path_exposure

ITERATIONS = 600
"""Stops RRT* by iterations, which does not depend on the machine's load (the budget is a safety net)."""

START, GOAL = Waypoint(5.0, 45.0), Waypoint(95.0, 45.0)
WATCHER = (Observer(50.0, 50.0, 2.0, range_m=25.0),)
"""Flat ground: the observer sees everything within 25 m, so the straight line is about half seen and
a detour south of the circle (about 14 % longer) is hidden."""


@pytest.fixture(scope="module")
def plans(flat_terrain: ElevationMap):
    plain = ExpertPlanner(flat_terrain).plan(START, GOAL, time_s=60, seed=2, iterations=ITERATIONS)
    aware_planner = ExpertPlanner(flat_terrain, ExpertConfig(gamma=20.0))
    aware = aware_planner.plan(START, GOAL, time_s=60, seed=2, iterations=ITERATIONS, observers=WATCHER)
    return plain, aware, aware_planner


def test_the_planner_hides_from_the_observer(plans, flat_terrain) -> None:
    plain, aware, _ = plans
    assert plain.feasible and aware.feasible, (plain.reason, aware.reason)
    seen_plain = path_exposure(plain.positions, flat_terrain, WATCHER).share
    seen_aware = path_exposure(aware.positions, flat_terrain, WATCHER).share
    assert seen_plain > 0.4
    assert seen_aware < 0.25 * seen_plain
    assert plain.metrics(flat_terrain).length_m < aware.metrics(flat_terrain).length_m < 1.5 * 90.0


def test_it_optimises_the_cost_with_the_exposure_term(plans, flat_terrain) -> None:
    """The aware path is cheaper than the plain one under the exposure-aware cost, and dearer without it."""
    plain, aware, planner = plans
    floor = planner.exposure_floor(WATCHER, planner._floor.window)
    cfg, datum = planner.config, planner.z_datum
    assert noe_path_cost(aware.positions, cfg, datum, floor) < noe_path_cost(plain.positions, cfg, datum, floor)
    assert noe_path_cost(aware.positions, cfg, datum) > noe_path_cost(plain.positions, cfg, datum)


def test_the_reported_cost_is_the_cost_of_the_samples(plans) -> None:
    """motionCost scores each motion's chord; the 0.15 m samples of the Owen curves agree within 3 %."""
    _, aware, planner = plans
    sampled = noe_path_cost(aware.positions, planner.config, planner.z_datum, planner._floor)
    assert aware.extras["cost"] == pytest.approx(sampled, rel=0.03)


def test_no_observers_or_no_weight_is_the_plain_expert(plans, flat_terrain) -> None:
    plain, _, _ = plans
    unweighted = ExpertPlanner(flat_terrain, ExpertConfig(gamma=0.0)).plan(
        START, GOAL, time_s=60, seed=2, iterations=ITERATIONS, observers=WATCHER)
    assert np.array_equal(unweighted.positions, plain.positions)


def test_a_motion_scores_the_share_of_its_chord_that_is_seen(small_terrain) -> None:
    observers = (Observer(20.0, 30.0), Observer(100.0, 90.0, 5.0))
    floor = ExposureFloor(small_terrain, observers, (0.0, 0.0, 120.0, 120.0))
    rng = np.random.default_rng(0)
    for _ in range(50):
        a, b = rng.uniform(5, 115, 2), rng.uniform(5, 115, 2)
        za, zb = (float(small_terrain.elevation(*p)) + rng.uniform(3, 15) for p in (a, b))
        length = float(np.hypot(*(b - a)))
        fraction = floor.exposed_fraction(a[0], a[1], za, b[0], b[1], zb, length)
        n = max(1, min(24, int(np.ceil(length / 2.0))))
        t = (np.arange(n) + 0.5) / n
        mid = np.column_stack([a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), za + t * (zb - za)])
        expected = np.mean(mid[:, 2] >= np.asarray(floor.floor.elevation(mid[:, 0], mid[:, 1])))
        assert fraction == pytest.approx(expected, abs=1e-9)


def test_a_motion_along_the_map_edge_is_scored(small_terrain) -> None:
    floor = ExposureFloor(small_terrain, (Observer(60.0, 60.0, 50.0),), (0.0, 0.0, 120.0, 120.0))
    z = float(small_terrain.elevation(120.0, 120.0)) + 10.0
    assert floor.exposed_fraction(120.0, 0.0, z, 120.0, 120.0, z, 120.0) == 1.0
    assert floor.exposed_fraction(0.0, 120.0, z, 120.0, 120.0, z, 120.0) == 1.0


def test_observers_off_the_map_are_refused(flat_terrain) -> None:
    with pytest.raises(NoeError, match="outside the map"):
        ExpertPlanner(flat_terrain).plan(START, GOAL, time_s=1, observers=(Observer(500.0, 5.0),))


@pytest.fixture()
def hills_file(tmp_path, small_terrain) -> str:
    from terrains import save_terrain

    return str(save_terrain(small_terrain, tmp_path / "hills.npz"))


def test_cli_plans_against_observers_and_writes_the_exposure(tmp_path, hills_file, small_terrain) -> None:
    import json

    import noe

    out = tmp_path / "path.json"
    rc = noe.main(["expert", "--terrain", hills_file, "--start", "20,20", "--goal", "90,40", "--time-s", "2",
                   "--observers", "10,100; 100,10,5,80", "--exposure-weight", "25", "--out", str(out)])
    doc = json.loads(out.read_text())
    assert rc == 0 and doc["feasible"]
    expected = path_exposure(np.array(doc["waypoints"]), small_terrain,
                             [Observer(10, 100), Observer(100, 10, 5, 80)])
    assert doc["exposure"] == pytest.approx({"share": expected.share, "mean_observers": expected.mean_observers})


@pytest.mark.parametrize("flag, value, message", [
    ("--observers", "130,10", "outside the map"), ("--observers", "10,10,-1", "under the terrain"),
    ("--observers", "10,10,2,0", "range_m must be positive"), ("--observers", ";".join(["5,5"] * 17), "at most 16"),
    ("--observers", "10;20", "X,Y"), ("--exposure-weight", "-1", "--exposure-weight must be non-negative"),
])
def test_cli_bad_observers_exit_2_with_one_line(tmp_path, hills_file, capsys, flag, value, message) -> None:
    import noe

    argv = ["expert", "--terrain", hills_file, "--start", "20,20", "--goal", "90,40", "--time-s", "1",
            "--observers", "10,100", "--out", str(tmp_path / "p.json")]
    if flag in argv:
        argv[argv.index(flag) + 1] = value
    else:
        argv += [flag, value]
    assert noe.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("noe: error: ") and message in err[-1]
    assert not (tmp_path / "p.json").exists()
