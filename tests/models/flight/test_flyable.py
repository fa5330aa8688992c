"""Owen curves through waypoints: they keep the turn radius and climb limit, and repair what they must.

The limits are measured here from the sampled positions alone (heading change over arc length,
rise over horizontal run), not with the code that builds the curves.
"""

from __future__ import annotations

import numpy as np
import pytest

from models.config import ExpertConfig
from models.evaluation.metrics import dynamic_infeasible_share
from models.expert.verification import verify_path
from models.flight.flyable import climb_limit_rad, flyable_path, spaced

EXPERT = ExpertConfig()


def measured_limits(positions: np.ndarray) -> tuple[float, float]:
    """(smallest turn radius, steepest flight-path angle) of a finely sampled path, from positions only."""
    d = np.diff(positions, axis=0)
    run = np.hypot(d[:, 0], d[:, 1])
    keep = run > 1e-3
    heading = np.unwrap(np.arctan2(d[keep, 1], d[keep, 0]))
    mid = 0.5 * (run[keep][1:] + run[keep][:-1])
    turn_rate = np.abs(np.diff(heading)) / np.maximum(mid, 1e-9)  # rad per horizontal metre
    climb = np.arctan2(np.abs(d[keep, 2]), run[keep])
    return float(np.inf if turn_rate.max() == 0 else 1.0 / turn_rate.max()), float(climb.max())


def zigzag(n: int = 10, spacing: float = 8.0, lateral: float = 8.0, climb: float = 9.0) -> np.ndarray:
    """A policy-like polyline with corners, and steps up steeper than the climb limit."""
    k = np.arange(n + 1, dtype=float)
    return np.column_stack([20 + spacing * k, 50 + lateral * (k % 2), 20 + climb * np.minimum(k, 3)])


def test_owen_curves_keep_the_turn_radius_and_climb_limit(flat_terrain) -> None:
    points = zigzag()
    assert dynamic_infeasible_share(points, 3.0, 0.6) > 0.2  # the polyline itself cannot be flown
    fly = flyable_path(0.0, points, EXPERT, min_spacing_m=6.0)
    radius, climb = measured_limits(fly.positions)
    assert radius >= 3.0 * 0.98 and climb <= 0.6 + 1e-6
    assert dynamic_infeasible_share(fly.positions, 3.0, 0.6) == 0.0
    assert verify_path(fly.positions, flat_terrain).within_limits
    steps = np.linalg.norm(np.diff(fly.positions, axis=0), axis=1)
    assert np.median(steps) == pytest.approx(0.15, abs=1e-4) and 0.14 < steps[:-1].min() <= steps.max() <= 0.15 + 1e-9
    for point in fly.points[1:]:  # through every waypoint kept
        assert np.linalg.norm(fly.positions - point, axis=1).min() < 0.08
    assert len(fly.kept) + fly.dropped == len(points)
    assert fly.quaternions_wxyz.shape == (len(fly.positions), 4)
    np.testing.assert_allclose(np.linalg.norm(fly.quaternions_wxyz, axis=1), 1.0)


def test_the_first_heading_is_the_vehicles(flat_terrain) -> None:
    points = np.array([[50.0, 50, 20], [60, 50, 20], [70, 50, 20]])
    fly = flyable_path(np.pi / 2, points, EXPERT, min_spacing_m=6.0)  # flying north, waypoints east
    first = fly.positions[1] - fly.positions[0]
    assert np.arctan2(first[1], first[0]) == pytest.approx(np.pi / 2, abs=0.06)
    assert measured_limits(fly.positions)[0] >= 3.0 * 0.98


def test_bunched_waypoints_are_dropped() -> None:
    points = np.array([[0.0, 0, 20], [10, 0, 20], [11, 0.5, 20], [11.5, 1, 20], [20, 0, 20], [30, 0, 20]])
    np.testing.assert_array_equal(spaced(points, 6.0), [0, 1, 4, 5])
    fly = flyable_path(0.0, points, EXPERT, min_spacing_m=6.0)
    assert fly.dropped == 2 and list(fly.kept) == [0, 1, 4, 5]


def test_a_steep_short_climb_is_reached_with_the_heading_turned() -> None:
    """10 m ahead and 10 m up, heading straight on: OMPL has no Owen curve so (STACK.md); with the
    heading at the point turned, the longer curve climbs there, and the point stays where it is."""
    from models.expert.owen import owen_space, owen_state, segment_length

    space = owen_space(EXPERT.turn_radius_m, climb_limit_rad(EXPERT))
    assert segment_length(space, owen_state(space, (0, 0, 20, 0)), owen_state(space, (10, 0, 30, 0))) is None
    points = np.array([[0.0, 0, 20], [10, 0, 30], [20, 0, 30]])
    fly = flyable_path(0.0, points, EXPERT, min_spacing_m=6.0)
    assert fly.dropped == 0 and list(fly.kept) == [0, 1, 2]
    assert np.linalg.norm(fly.positions - points[1], axis=1).min() < 0.08
    radius, climb = measured_limits(fly.positions)
    assert radius >= 3.0 * 0.98 and climb <= 0.6


def test_a_plan_that_does_not_move_gives_none() -> None:
    points = np.array([[0.0, 0, 20], [0.2, 0, 20], [0.3, 0.1, 20]])
    assert flyable_path(0.0, points, EXPERT, min_spacing_m=6.0) is None
