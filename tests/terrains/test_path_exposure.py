"""Path exposure: the share of length seen, and the mean number of observers seeing it."""

from __future__ import annotations

import numpy as np
import pytest

from terrains import ElevationMap
from terrains.observers import Observer
from terrains.path_exposure import path_exposure


@pytest.fixture(scope="module")
def wall() -> ElevationMap:
    """Flat ground at 0 m with a 20 m wall along x = 50 m."""
    z = np.zeros((101, 101), dtype=np.float32)
    z[:, 50] = 20.0
    return ElevationMap(z, 1.0)


def test_a_path_behind_the_wall_is_hidden_and_one_in_front_seen(wall) -> None:
    observers = [Observer(10.0, 50.0), Observer(20.0, 30.0, 3.0)]
    behind = path_exposure([[60.0, 10.0, 5.0], [90.0, 90.0, 5.0]], wall, observers)
    assert behind.share == 0.0 and behind.mean_observers == 0.0
    front = path_exposure([[30.0, 10.0, 5.0], [40.0, 90.0, 5.0]], wall, observers)
    assert front.share == pytest.approx(1.0) and front.mean_observers == pytest.approx(2.0)
    assert front.exposed.all() and front.seen.shape == (len(front.points), 2)


def test_the_share_is_of_length_whatever_the_waypoint_spacing(wall) -> None:
    """Half the path in front of the wall (seen), half behind (hidden), however it is sampled."""
    observers = [Observer(10.0, 50.0)]
    sparse = path_exposure([[20.0, 50.0, 5.0], [40.0, 70.0, 5.0], [60.0, 70.0, 5.0], [80.0, 50.0, 5.0]], wall,
                           observers)
    dense_xy = np.vstack([np.linspace([20, 50], [40, 70], 40), np.linspace([40, 70], [60, 70], 7)[1:],
                          np.linspace([60, 70], [80, 50], 90)[1:]])
    dense = path_exposure(np.column_stack([dense_xy, np.full(len(dense_xy), 5.0)]), wall, observers)
    seen_length = np.hypot(20, 20) + 10.0  # up to the wall (x = 50 m): the diagonal and half the middle leg
    total = 2 * np.hypot(20, 20) + 20.0
    assert sparse.share == pytest.approx(seen_length / total, abs=0.01)
    assert dense.share == pytest.approx(sparse.share, abs=0.005)


def test_range_limits_what_is_seen(wall) -> None:
    path = [[0.0, 0.0, 5.0], [0.0, 100.0, 5.0]]
    share = path_exposure(path, wall, [Observer(0.0, 0.0, 2.0, range_m=25.0)]).share
    assert share == pytest.approx(0.25, abs=0.01)


def test_no_path_no_number(wall) -> None:
    assert np.isnan(path_exposure(np.zeros((0, 3)), wall, [Observer(1.0, 1.0)]).share)
    assert np.isnan(path_exposure([[1.0, 1.0, 5.0]], wall, [Observer(1.0, 1.0)]).share)
