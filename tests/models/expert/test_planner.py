"""The OMPL expert on small real terrains: constraints, determinism, optimality, bad requests."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from models.config import ExpertConfig
from models.expert.objective import noe_path_cost
from models.expert.planner import ExpertPlanner
from models.expert.verification import verify_path
from models.path import Waypoint
from terrains import ElevationMap, NoeError, Refusal
from terrains.camera import euler_from_quaternion

BUDGET_S = 20.0
"""Safety net only: the tests stop RRT* by iterations, which does not depend on the machine's load."""


@pytest.fixture(scope="module")
def hills_planner(small_terrain: ElevationMap) -> ExpertPlanner:
    return ExpertPlanner(small_terrain)


@pytest.fixture(scope="module")
def hills_path(hills_planner: ExpertPlanner):
    return hills_planner.plan(Waypoint(10, 10), Waypoint(105, 100), time_s=BUDGET_S, seed=3, iterations=600)


def test_plan_satisfies_every_constraint(hills_planner, hills_path, small_terrain) -> None:
    path = hills_path
    assert path.feasible, path.reason
    check = verify_path(path.positions, small_terrain, hills_planner.config)
    assert check.ok, check.describe()
    assert check.min_clearance_m >= hills_planner.config.min_clearance_m - 1e-6
    start_z = hills_planner.layers.middle(10, 10)
    assert np.allclose(path.positions[0], [10, 10, start_z])
    goal = np.array([105, 100, hills_planner.layers.middle(105, 100)])
    assert np.linalg.norm(path.positions[-1] - goal) <= hills_planner.config.goal_tolerance_m


def test_output_is_sampled_at_cruise_speed_with_matching_orientations(hills_path) -> None:
    p, q = hills_path.positions, hills_path.quaternions_wxyz
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert steps.max() <= 0.15 + 1e-6
    assert np.median(steps) == pytest.approx(0.15, abs=1e-4)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    d = np.diff(p, axis=0)
    for k in range(0, len(d), 97):  # orientation = direction of travel: yaw, and pitch = climb angle
        roll, pitch, yaw = euler_from_quaternion(q[k])
        assert roll == pytest.approx(0.0, abs=1e-9)
        assert pitch == pytest.approx(math.atan2(d[k, 2], math.hypot(d[k, 0], d[k, 1])), abs=1e-6)
        assert math.cos(yaw - math.atan2(d[k, 1], d[k, 0])) > math.cos(0.05)


def test_reported_cost_is_the_noe_cost_of_the_samples(hills_planner, hills_path) -> None:
    """motionCost integrates z linearly along each Owen segment; the 0.15 m samples agree."""
    sampled = noe_path_cost(hills_path.positions, hills_planner.config, hills_planner.z_datum)
    assert hills_path.extras["cost"] == pytest.approx(sampled, rel=5e-3)
    assert hills_path.extras["first_solution_s"] is not None


def test_same_seed_same_path_other_seed_other_path(hills_planner) -> None:
    plans = [hills_planner.plan(Waypoint(10, 60), Waypoint(100, 30), time_s=BUDGET_S, seed=s, iterations=300)
             for s in (3, 3, 4)]
    assert all(p.feasible for p in plans)
    assert np.array_equal(plans[0].positions, plans[1].positions)
    assert plans[0].extras["cost"] == plans[1].extras["cost"]
    assert not np.array_equal(plans[0].positions, plans[2].positions)


def test_more_iterations_lower_the_cost(hills_planner) -> None:
    """RRT* is anytime: the same seed run longer continues the same samples and can only improve."""
    short, long = (hills_planner.plan(Waypoint(10, 60), Waypoint(100, 30), time_s=BUDGET_S, seed=1, iterations=n)
                   for n in (300, 1200))
    assert short.feasible and long.feasible
    assert long.extras["cost"] < short.extras["cost"]
    costs = [c for _, c in long.extras["cost_trace"]]
    assert costs == sorted(costs, reverse=True) and len(costs) >= 2


def test_flat_terrain_optimum_is_the_straight_line_on_the_lower_layer(flat_terrain) -> None:
    planner = ExpertPlanner(flat_terrain)
    z = 10.0 + 5.0 + 0.1  # the lower layer is 15 m here; start and goal just above it
    path = planner.plan(Waypoint(10, 50, z, 0.0), Waypoint(90, 50, z, 0.0), time_s=BUDGET_S, seed=0, iterations=200)
    assert path.feasible, path.reason
    assert path.metrics(flat_terrain).length_m == pytest.approx(80.0, rel=1e-3)
    assert np.allclose(path.positions[:, 1], 50.0, atol=1e-6)
    assert np.allclose(path.positions[:, 2], z, atol=1e-6)


def test_noe_objective_flies_lower_than_length_only(flat_terrain) -> None:
    """From mid-band to mid-band over flat ground: length only keeps the straight line at 20 m;
    the NOE cost dives toward the 15 m lower layer and has the lower NOE cost."""
    start, goal = Waypoint(5, 50, yaw=0.0), Waypoint(95, 50, yaw=0.0)
    noe = ExpertPlanner(flat_terrain)
    length_only = ExpertPlanner(flat_terrain, ExpertConfig(beta=0.0))
    a = noe.plan(start, goal, time_s=BUDGET_S, seed=2, iterations=300)
    b = length_only.plan(start, goal, time_s=BUDGET_S, seed=2, iterations=300)
    assert a.feasible and b.feasible
    assert b.metrics(flat_terrain).mean_z_m == pytest.approx(20.0, abs=0.05)
    assert a.metrics(flat_terrain).mean_z_m < 18.5
    cost = ExpertConfig()
    assert noe_path_cost(a.positions, cost, noe.z_datum) < noe_path_cost(b.positions, cost, noe.z_datum)


def test_a_cliff_too_steep_to_climb_is_infeasible() -> None:
    """A 40 m step across the whole map: the 10 m band cannot be climbed at 0.6 rad in 1 m."""
    z = np.full((61, 61), 0.0, dtype=np.float32)
    z[:, 31:] = 40.0
    planner = ExpertPlanner(ElevationMap(z, 1.0), ExpertConfig(clearance_mode="vertical"))
    path = planner.plan(Waypoint(5, 30), Waypoint(55, 30), time_s=1.0, seed=0)
    assert not path.feasible
    assert "no path" in path.reason and len(path.positions) == 0


@pytest.mark.parametrize("start, goal, words", [
    (Waypoint(-5, 10), Waypoint(50, 50), "start (-5.0, 10.0) is outside the map"),
    (Waypoint(10, 10), Waypoint(50, 121), "goal (50.0, 121.0) is outside the map"),
    (Waypoint(10, 10), Waypoint(84, 84, 20.0), "goal z = 20.0 m is under the terrain"),
    (Waypoint(10, 10, 100.0), Waypoint(50, 50), "start z = 100.0 m is outside the elevation layers"),
    (Waypoint(10, 10, 3.0), Waypoint(50, 50), "start z = 3.0 m is outside the elevation layers"),
])
def test_requests_that_cannot_be_flown_say_why(hills_planner, start, goal, words) -> None:
    refusal = hills_planner.resolve(start, goal)
    assert isinstance(refusal, Refusal) and words in refusal.reason
    assert isinstance(refusal.error(), NoeError) and str(refusal.error()) == refusal.reason
    path = hills_planner.plan(start, goal, time_s=1.0)
    assert not path.feasible
    assert path.reason == refusal.reason


def test_a_request_that_can_be_flown_resolves_to_states(hills_planner) -> None:
    start, goal = hills_planner.resolve(Waypoint(10, 10), Waypoint(50, 50, yaw=0.5))
    assert start[:2] == (10, 10) and start[2] == pytest.approx(float(hills_planner.layers.middle(10, 10)))
    assert start[3] == pytest.approx(math.pi / 4) and goal[3] == 0.5  # toward the goal unless given


class _Pose:
    """A pose from another layer (the server's messages): no validation of its own."""

    def __init__(self, x, y, z=None, yaw=None) -> None:  # noqa: ANN001
        self.x, self.y, self.z, self.yaw = x, y, z, yaw


@pytest.mark.parametrize("start, goal", [
    (_Pose(float("nan"), 10.0), _Pose(50.0, 50.0)),
    (_Pose(10.0, 10.0), _Pose(50.0, 50.0, z=float("inf"))),
    (_Pose(10.0, 10.0, yaw="north"), _Pose(50.0, 50.0)),
])
def test_malformed_requests_raise(hills_planner, start, goal) -> None:
    with pytest.raises(NoeError):
        hills_planner.plan(start, goal, time_s=1.0)


@pytest.mark.parametrize("kwargs", [{"time_s": 0.0}, {"time_s": float("nan")}, {"seed": -1}])
def test_bad_budgets_and_seeds_raise(hills_planner, kwargs) -> None:
    with pytest.raises(NoeError):
        hills_planner.plan(Waypoint(10, 10), Waypoint(50, 50), **kwargs)


def test_pickles_as_map_and_config(hills_planner) -> None:
    """Worker processes get the planner by pickle: the map and config, not its layers or OMPL objects."""
    data = pickle.dumps(hills_planner)
    assert len(data) < 2 * hills_planner.emap.elevations.nbytes + 10_000
    clone = pickle.loads(data)
    assert clone.config == hills_planner.config
    assert np.array_equal(clone.layers.lower.elevations, hills_planner.layers.lower.elevations)


def _plan_in_worker(planner: ExpertPlanner, seed: int):  # noqa: ANN202
    return planner.plan(Waypoint(10, 60), Waypoint(100, 30), time_s=BUDGET_S, seed=seed, iterations=300)


def test_plans_in_worker_processes_match_plans_here(hills_planner) -> None:
    """The way callers keep responsive (solve() holds the GIL): the same answers from a process pool."""
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=1) as pool:
        remote = list(pool.map(_plan_in_worker, [hills_planner] * 2, [0, 2]))
    for seed, path in zip((0, 2), remote, strict=True):
        assert path.feasible and np.array_equal(path.positions, _plan_in_worker(hills_planner, seed).positions)


def test_rrtconnect_baseline_finds_a_valid_path(hills_planner, small_terrain) -> None:
    planner = ExpertPlanner(small_terrain, ExpertConfig(algorithm="rrtconnect"))
    path = planner.plan(Waypoint(10, 10), Waypoint(105, 100), time_s=5.0, seed=0)
    assert path.feasible, path.reason
    assert verify_path(path.positions, small_terrain).ok
    assert path.extras["algorithm"] == "rrtconnect" and path.extras["first_solution_s"] <= path.planning_time_s


def _owen_space():
    from ompl import base as ob

    space = ob.OwenStateSpace(3.0, 0.6)
    bounds = ob.RealVectorBounds(3)
    for axis, high in enumerate((100.0, 100.0, 80.0)):
        bounds.setLow(axis, 0.0)
        bounds.setHigh(axis, high)
    space.setBounds(bounds)
    return space


def _random_pairs(space, n: int):  # noqa: ANN001
    rng = np.random.default_rng(0)
    for _ in range(n):
        a, b = space.allocState(), space.allocState()
        for state in (a, b):
            state[0], state[1], state[2] = rng.uniform(0, 100, 2).tolist() + [float(rng.uniform(0, 80))]
            state.setYaw(float(rng.uniform(-np.pi, np.pi)))
        yield a, b


def test_owen_segments_change_z_linearly_with_arc_length() -> None:
    """What the objective's one-``distance``-per-motion z integral relies on (docs/expert.md), re-checked
    on random pairs, climbs steep enough for helices included, wherever an Owen path exists."""
    space = _owen_space()
    s = space.allocState()
    t = np.linspace(0, 1, 41)
    checked = 0
    for a, b in _random_pairs(space, 100):
        if space.getPath(a, b) is None:
            continue
        z = []
        for f in t:
            space.interpolate(a, b, float(f), s)
            z.append(s[2])
        assert np.allclose(z, a[2] + t * (b[2] - a[2]), atol=1e-6 * max(1.0, abs(b[2] - a[2])))
        checked += 1
    assert checked >= 90


def test_motions_without_an_owen_path_are_rejected() -> None:
    """For some pairs no Owen path exists, yet ``distance`` is finite and ``interpolate`` stays put;
    the space's default motion validator, which the expert uses, must reject those motions."""
    from ompl import base as ob
    from ompl import geometric as og

    space = _owen_space()
    setup = og.SimpleSetup(space)
    setup.setStateValidityChecker(lambda state: True)
    si = setup.getSpaceInformation()
    assert isinstance(si.getMotionValidator(), ob.OwenMotionValidator)
    missing = [(a, b) for a, b in _random_pairs(space, 200) if space.getPath(a, b) is None]
    assert missing
    assert not any(si.checkMotion(a, b) for a, b in missing)
    assert np.isfinite(space.distance(*missing[0]))


def test_a_dip_under_the_lower_layer_between_motion_checks_is_lifted_back_into_the_band(flat_terrain) -> None:
    """What the planner does with a curve that left the band between two motion checks: the profile
    refitted within the climb limit, the horizontal curve kept, the path checked again."""
    planner = ExpertPlanner(flat_terrain)
    x = np.arange(10.0, 60.0, 0.15)
    z = 16.0 - 1.5 * np.exp(-(((x - 35.0) / 3.0) ** 2))  # down to 14.5: 0.5 m under the 15 m layer
    dipped = np.column_stack([x, np.full_like(x, 50.0), z])
    before = verify_path(dipped, flat_terrain)
    assert before.safe and not before.between_layers
    repaired, check, lifted = planner._into_band(dipped)
    assert check.ok and np.array_equal(repaired[:, :2], dipped[:, :2])
    assert repaired[:, 2].min() >= 15.0 + planner.margin_m - 1e-9 and lifted == pytest.approx(0.55, abs=0.01)
    assert repaired[0, 2] == dipped[0, 2] and repaired[-1, 2] == dipped[-1, 2]
