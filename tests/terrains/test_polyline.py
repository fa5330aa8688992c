"""Polylines: lengths, arc lengths, climb angles, points at arc lengths and dense resampling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from terrains.polyline import arc_length, climb_angles, densify, points_at, polyline_length, segment_lengths

L_PATH = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0], [3.0, 4.0, 12.0], [3.0, 10.0, 20.0]])
"""Segments of 5, 12 and 10 m: level, straight up, and climbing at atan(8 / 6)."""


def test_lengths_and_arc_lengths_by_hand() -> None:
    assert segment_lengths(L_PATH).tolist() == [5.0, 12.0, 10.0]
    assert polyline_length(L_PATH) == 27.0 and polyline_length(L_PATH[:1]) == 0.0
    assert arc_length(L_PATH).tolist() == [0.0, 5.0, 17.0, 27.0]
    assert arc_length(L_PATH, horizontal=True).tolist() == [0.0, 5.0, 5.0, 11.0]  # the track only
    assert arc_length(L_PATH[:1]).tolist() == [0.0]


def test_climb_angles_by_hand() -> None:
    assert climb_angles(L_PATH) == pytest.approx([0.0, math.pi / 2, math.atan2(8.0, 6.0)])
    assert climb_angles(L_PATH[::-1]) == pytest.approx([-math.atan2(8.0, 6.0), -math.pi / 2, 0.0])


def test_points_at_interpolates_along_the_path_and_clamps_at_its_ends() -> None:
    arc = arc_length(L_PATH)
    got = points_at(L_PATH, arc, np.array([-1.0, 2.5, 11.0, 22.0, 99.0]))
    assert got == pytest.approx(np.array([[0.0, 0.0, 0.0], [1.5, 2.0, 0.0], [3.0, 4.0, 6.0], [3.0, 7.0, 16.0],
                                          [3.0, 10.0, 20.0]]))
    assert points_at(L_PATH, arc, 5.0) == pytest.approx(L_PATH[1])  # a scalar gives one point


def test_densify_keeps_the_vertices_and_bounds_the_spacing() -> None:
    p = np.array([[0.0, 0, 0], [1.0, 0, 0], [1.0, 2.5, 0]])
    d = densify(p, 0.3)
    assert np.allclose(d[0], p[0]) and np.allclose(d[-1], p[-1])
    assert any(np.allclose(q, p[1]) for q in d)
    assert segment_lengths(d).max() <= 0.3 + 1e-12
    assert polyline_length(d) == pytest.approx(polyline_length(p))
