"""The paired bootstrap of ours against BC, against hand computations."""

from __future__ import annotations

import numpy as np
import pytest

from models.evaluation.statistics import paired_bootstrap
from terrains import NoeError


def test_constant_improvement_has_a_point_interval() -> None:
    bc = np.array([20.0, 30.0, 25.0, 40.0])
    c = paired_bootstrap(bc, bc - 2.0)
    assert c.n == 4 and c.difference == pytest.approx(2.0)
    assert c.difference_ci == pytest.approx((2.0, 2.0))
    assert c.lower_pct == pytest.approx(100 * 2.0 / 28.75)
    assert c.mean_a == pytest.approx(28.75) and c.mean_b == pytest.approx(26.75)


def test_two_pairs_span_the_two_differences() -> None:
    # differences 1 and 3: resampled means are 1 (p 1/4), 2 (1/2) and 3 (1/4), so the 2.5 % and
    # 97.5 % quantiles are exactly 1 and 3
    c = paired_bootstrap(np.array([11.0, 13.0]), np.array([10.0, 10.0]))
    assert c.difference == pytest.approx(2.0) and c.difference_ci == (1.0, 3.0)
    # relative: 1 - 10 / mean(bc) over resamples of bc (11, 12, 13)
    assert c.lower_pct_ci == pytest.approx((100 * (1 - 10 / 11), 100 * (1 - 10 / 13)))


def test_resampling_is_with_replacement() -> None:
    # differences 0, 0, 3: three draws of the 3 (p = 1/27 > 2.5 %) give a mean of 3, none gives 0
    # (p = 8/27): so the interval is [0, 3]; resampling without replacement would give [1, 1]
    c = paired_bootstrap(np.array([5.0, 5.0, 8.0]), np.array([5.0, 5.0, 5.0]))
    assert c.difference_ci == (0.0, 3.0)
    assert paired_bootstrap(np.array([5.0, 5.0, 8.0]), np.array([5.0, 5.0, 5.0]), seed=0) == c  # seeded


def test_pairs_without_a_value_are_dropped_and_bad_input_refused() -> None:
    c = paired_bootstrap(np.array([12.0, np.nan, 14.0]), np.array([10.0, 9.0, np.nan]))
    assert c.n == 1 and c.difference_ci == (2.0, 2.0)
    with pytest.raises(NoeError, match="one value per pair"):
        paired_bootstrap(np.zeros(3), np.zeros(2))
    with pytest.raises(NoeError, match="no pair"):
        paired_bootstrap(np.array([np.nan]), np.array([1.0]))
