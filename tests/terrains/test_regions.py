"""The paper's split: the south-west quarter for data, the rest unseen."""

from __future__ import annotations

import numpy as np
import pytest

from terrains import NoeError, Region, TerrainSplit


def test_quarters_cover_the_map_without_overlap(small_terrain) -> None:
    split = TerrainSplit.of(small_terrain)
    assert split.train.bounds == (0.0, 0.0, 60.0, 60.0)
    assert split.unseen.bounds == (0.0, 0.0, 120.0, 120.0)
    assert split.train.area_m2 == pytest.approx(120.0**2 / 4)
    assert split.unseen.area_m2 == pytest.approx(3 * 120.0**2 / 4)
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 120, (20_000, 2))
    in_train, in_unseen = split.train.contains(p[:, 0], p[:, 1]), split.unseen.contains(p[:, 0], p[:, 1])
    assert np.all(in_train | in_unseen)
    assert not np.any(in_train & in_unseen)  # random points never land on the shared border lines
    assert in_train.mean() == pytest.approx(0.25, abs=0.02)


def test_samples_are_inside_and_uniform(small_terrain) -> None:
    split = TerrainSplit.of(small_terrain, margin_m=5.0)
    rng = np.random.default_rng(1)
    for region in (split.train, split.unseen):
        pts = region.sample(rng, 4000)
        assert pts.shape == (4000, 2)
        assert np.all(region.contains(pts[:, 0], pts[:, 1]))
        assert np.all(small_terrain.contains(pts[:, 0], pts[:, 1]))
    unseen = split.unseen.sample(rng, 20_000)
    # the L-shaped unseen region with 5 m margins: 110 m x 50 m of its 8000 m^2 lie north
    assert split.unseen.area_m2 == pytest.approx(50 * 50 + 110 * 50)
    assert (unseen[:, 1] > 60.0).mean() == pytest.approx(5500 / 8000, abs=0.02)
    assert not np.any(split.train.contains(unseen[:, 0], unseen[:, 1]))
    assert unseen[:, 0].min() >= 5.0 and unseen[:, 1].max() <= 115.0


def test_bad_regions(small_terrain) -> None:
    with pytest.raises(NoeError, match="margin_m"):
        TerrainSplit.of(small_terrain, margin_m=40.0)
    with pytest.raises(NoeError, match="empty rectangle"):
        Region("x", ((5.0, 0.0, 5.0, 1.0),))
