"""The evaluation's figures show what was measured: the paths, their profiles, depth and exposure.

Paths behind a 12 m wall (x = 40) from an observer at (10, 50): along x = 60 at 8 m they are
hidden, at 20 m seen; a third path crosses the wall, so its terrain profile shows it.
"""

from __future__ import annotations

import numpy as np
import pytest

from models.config import ExpertConfig
from models.evaluation.exposure_study import HEIGHT_BINS_M
from models.evaluation.figures import (
    PLANNER_COLOURS,
    altitude_profiles_figure,
    depth_figure,
    exposure_vs_height_figure,
    paths_map_figure,
)
from models.evaluation.metrics import EvaluationPair, PairResult, result_for
from models.path import PlannedPath
from models.policy.processing import log_depth
from terrains import ElevationMap, NoeError, Observer, TerrainSplit
from terrains.polyline import arc_length, densify


@pytest.fixture(scope="module")
def wall() -> ElevationMap:
    z = np.zeros((101, 101), np.float32)
    z[:, 40] = 12.0
    return ElevationMap(z, 1.0)


def flown(name: str, pair: EvaluationPair, points: np.ndarray, emap: ElevationMap, **kw: object) -> PairResult:
    path = PlannedPath(name, True, points, np.tile([1.0, 0, 0, 0], (len(points), 1)), 0.0)
    return result_for(name, pair, path, emap, ExpertConfig(), 0.0, **kw)  # type: ignore[arg-type]


def line(a, b, n: int = 11) -> np.ndarray:
    return np.linspace(np.asarray(a, float), np.asarray(b, float), n)


@pytest.fixture(scope="module")
def by_planner(wall: ElevationMap) -> dict[str, list[PairResult]]:
    watch = (Observer(10.0, 50.0),)
    along = EvaluationPair(0, np.array([60.0, 10, 10]), np.array([60.0, 90, 10]), watch)
    across = EvaluationPair(1, np.array([20.0, 20, 25]), np.array([70.0, 20, 25]), watch)
    return {
        "bc": [flown("bc", along, line([60, 10, 20], [60, 90, 20]), wall),
               flown("bc", across, line([20, 20, 25], [70, 20, 25]), wall)],
        "ours": [flown("ours", along, line([60, 10, 8], [60, 90, 8]), wall),
                 flown("ours", across, np.zeros((0, 3)), wall)],  # no path: nothing drawn
    }


def test_the_map_draws_every_path_in_its_planners_colour(wall, by_planner) -> None:
    fig = paths_map_figure(wall, by_planner)
    ax = fig.axes[0]
    drawn = [(line.get_color(), line.get_xydata()) for line in ax.get_lines()]
    expected = [(PLANNER_COLOURS[name], r.path.positions[:, :2]) for name, rs in by_planner.items() for r in rs
                if len(r.path.positions)]
    assert len(drawn) == len(expected) == 3
    for (colour, xy), (want_colour, want_xy) in zip(drawn, expected, strict=True):
        assert colour == want_colour and np.array_equal(xy, want_xy)
    starts, goals = (c.get_offsets() for c in ax.collections)
    assert np.array_equal(starts, [[60.0, 10.0], [20.0, 20.0]]) and np.array_equal(goals, [[60.0, 90.0], [70.0, 20.0]])
    x0, y0, x1, y1 = TerrainSplit.of(wall).train.bounds
    quarter = ax.patches[0]
    assert quarter.get_xy() == (x0, y0) and (quarter.get_width(), quarter.get_height()) == (x1 - x0, y1 - y0)
    assert ax.images[0].get_extent() == [0.0, 100.0, 0.0, 100.0]


def test_the_profiles_draw_each_path_over_the_terrain_under_it(wall, by_planner) -> None:
    fig = altitude_profiles_figure(wall, by_planner)
    assert len(fig.axes) == 2  # one per pair
    along, across = fig.axes
    for name, z in (("bc", 20.0), ("ours", 8.0)):
        path, ground = [line for line in along.get_lines() if line.get_color() == PLANNER_COLOURS[name]]
        assert np.array_equal(path.get_ydata(), np.full(len(path.get_ydata()), z))
        assert path.get_xdata()[-1] == pytest.approx(80.0) and (np.asarray(ground.get_ydata()) == 0).all()
        assert ground.get_linestyle() == "--"
    path, ground = across.get_lines()  # ours has no path on this pair
    dense = densify(by_planner["bc"][1].path.positions, 0.5)
    assert np.array_equal(path.get_xdata(), arc_length(dense, horizontal=True))
    assert np.max(ground.get_ydata()) == pytest.approx(12.0)  # the wall
    assert np.asarray(ground.get_xdata())[np.argmax(ground.get_ydata())] == pytest.approx(20.0, abs=1.0)


def test_the_exposure_figure_bins_what_is_seen_by_height(wall, by_planner) -> None:
    along = {name: rs[:1] for name, rs in by_planner.items()}
    left, right = exposure_vs_height_figure(wall, along).axes[:2]
    heights = np.array([bar.get_height() for bar in left.patches])
    assert [bar.get_x() for bar in left.patches] == list(HEIGHT_BINS_M[:-1])
    seen_at = {HEIGHT_BINS_M[k]: h for k, h in enumerate(heights) if np.isfinite(h)}
    assert seen_at == {8.0: 0.0, 20.0: 1.0}  # hidden at 8 m behind the wall, seen at 20 m
    points = {tuple(c.get_facecolor()[0][:3]): c.get_offsets().tolist() for c in right.collections}
    assert sorted(points.values()) == [[[8.0, 0.0]], [[20.0, 1.0]]]


def test_the_depth_figure_shows_truth_prediction_and_their_error(wall, by_planner) -> None:
    rng = np.random.default_rng(0)
    depth_m = rng.uniform(5.0, 150.0, (8, 8)).astype(np.float32)
    truth = log_depth(depth_m, 5.0)
    predicted = truth + rng.normal(0.0, 0.05, truth.shape).astype(np.float32)
    pair = by_planner["bc"][0].pair
    results = [flown("bc", pair, line([60, 10, 20], [60, 90, 20]), wall, depth_images=(depth_m, predicted))]
    fig = depth_figure(results, log_depth_scale=5.0)
    shown = [np.asarray(ax.images[0].get_array()) for ax in fig.axes[:3]]
    assert np.array_equal(shown[0], truth) and np.array_equal(shown[1], predicted)
    assert np.array_equal(shown[2], np.abs(predicted - truth))
    assert f"mean {np.abs(predicted - truth).mean():.4f}" in fig.axes[2].get_title()
    with pytest.raises(NoeError, match="has no depth images"):
        depth_figure(by_planner["bc"], log_depth_scale=5.0)
