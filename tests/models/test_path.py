"""PlannedPath, its metrics and its path.json form."""

from __future__ import annotations

import json

import numpy as np
import pytest

from models.path import PlannedPath, Waypoint, json_safe, path_metrics
from terrains import NoeError


def _straight(n: int = 5) -> np.ndarray:
    return np.column_stack([np.linspace(10, 50, n), np.full(n, 40.0), np.full(n, 17.0)])


def test_metrics_of_a_straight_line_over_flat_ground(flat_terrain) -> None:
    m = path_metrics(_straight(), flat_terrain)
    assert m.length_m == pytest.approx(40.0)
    assert m.mean_z_m == pytest.approx(17.0)
    assert m.mean_agl_m == pytest.approx(7.0)
    assert m.min_clearance_m == pytest.approx(7.0)


def test_min_clearance_sees_the_terrain_between_sparse_waypoints(small_terrain) -> None:
    """Two waypoints well above ground on either side of the 30 m hill at (84, 84): the line hits it."""
    ends = np.array([[50.0, 84.0], [118.0, 84.0]])
    z = small_terrain.elevation(ends[:, 0], ends[:, 1]) + 8.0
    assert small_terrain.elevation(84.0, 84.0) > z.max() + 5
    m = path_metrics(np.column_stack([ends, z]), small_terrain)
    assert m.min_clearance_m < -5.0
    assert m.length_m == pytest.approx(float(np.hypot(68.0, z[1] - z[0])))


def test_mean_z_is_an_arc_length_mean(flat_terrain) -> None:
    """1 m level at z = 20, then one long segment down to z = 11: each segment weighs by its length
    (its mean z is the mean of its ends), not each vertex alike; an extra vertex changes nothing."""
    p = np.array([[0.0, 0.0, 20.0], [1.0, 0.0, 20.0], [10.0, 0.0, 11.0]])
    long = float(np.hypot(9.0, 9.0))
    expected = (1.0 * 20.0 + long * 15.5) / (1.0 + long)  # 15.83 m; the vertex mean would be 17.0 m
    # the mean runs over samples every 0.25 m at most: exact up to one sample's share of the length
    assert path_metrics(p, flat_terrain).mean_z_m == pytest.approx(expected, abs=0.02)
    split = np.insert(p, 2, [5.5, 0.0, 15.5], axis=0)  # the long segment's midpoint as a vertex
    assert path_metrics(split, flat_terrain).mean_z_m == pytest.approx(expected, abs=0.02)


def test_to_json_is_the_spec_form(flat_terrain) -> None:
    p = _straight()
    path = PlannedPath("expert", True, p, np.tile([1.0, 0, 0, 0], (len(p), 1)), 1.25, extras={"cost": 3.0})
    doc = path.to_json(flat_terrain)
    assert set(doc) == {"planner", "feasible", "waypoints", "length_m", "mean_z_m", "min_clearance_m",
                        "planning_time_s"}
    assert doc["waypoints"] == p.tolist()
    assert doc["length_m"] == pytest.approx(40.0) and doc["min_clearance_m"] == pytest.approx(7.0)
    json.dumps(doc, allow_nan=False)


def test_infeasible_json_says_why_and_stays_strict_json(flat_terrain) -> None:
    doc = PlannedPath.infeasible("expert", "start is outside the map", 0.5).to_json(flat_terrain)
    assert doc["feasible"] is False and doc["reason"] == "start is outside the map"
    assert doc["waypoints"] == [] and doc["mean_z_m"] is None and doc["min_clearance_m"] is None
    json.dumps(doc, allow_nan=False)


def test_json_safe_unwraps_numpy() -> None:
    out = json_safe({"a": np.float32(1.5), "b": np.arange(3), "c": np.bool_(True), "d": float("inf"), 1: (np.int64(2),)})
    assert out == {"a": 1.5, "b": [0, 1, 2], "c": True, "d": None, "1": [2]}
    assert type(out["a"]) is float and type(out["c"]) is bool


def test_positions_and_quaternions_must_match() -> None:
    with pytest.raises(NoeError, match="3 positions but 2 quaternions"):
        PlannedPath("x", True, np.zeros((3, 3)), np.zeros((2, 4)), 0.0)
    with pytest.raises(NoeError, match=r"positions must have shape \(T, 3\), got \(3, 2\)"):
        PlannedPath("x", True, np.zeros((3, 2)), np.zeros((2, 4)), 0.0)
    empty = PlannedPath("x", False, [], [], 0.0)
    assert empty.positions.shape == (0, 3) and empty.quaternions_wxyz.shape == (0, 4)


@pytest.mark.parametrize("text, expected", [("1,2", Waypoint(1, 2)), (" 1.5, 2 ,30", Waypoint(1.5, 2, 30)),
                                            ("1,2,3,0.5", Waypoint(1, 2, 3, 0.5))])
def test_waypoint_parse(text: str, expected: Waypoint) -> None:
    assert Waypoint.parse(text) == expected


@pytest.mark.parametrize("text", ["1", "1,2,3,4,5", "a,b", "1,nan", "inf,2", ""])
def test_waypoint_parse_rejects_bad_text(text: str) -> None:
    with pytest.raises(NoeError):
        Waypoint.parse(text)


def test_waypoint_rejects_non_finite_values() -> None:
    with pytest.raises(NoeError, match="z must be a finite number"):
        Waypoint(1.0, 2.0, float("nan"))
