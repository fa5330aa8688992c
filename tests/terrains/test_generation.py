"""The procedural generator: reproducible, the requested scale, and hilly enough to weave through."""

from __future__ import annotations

import numpy as np
import pytest

from terrains import NoeError, default_terrain, generate_terrain, terrain_id
from terrains.generation import gradient_noise


def test_same_seed_same_grid_bit_for_bit() -> None:
    a = generate_terrain(seed=11, size_m=160.0)
    b = generate_terrain(seed=11, size_m=160.0)
    assert a.elevations.tobytes() == b.elevations.tobytes()
    assert terrain_id(a) == terrain_id(b)


def test_other_seed_other_terrain() -> None:
    a = generate_terrain(seed=1, size_m=160.0)
    b = generate_terrain(seed=2, size_m=160.0)
    assert np.abs(a.elevations - b.elevations).mean() > 1.0
    assert terrain_id(a) != terrain_id(b)


@pytest.mark.parametrize(("size_m", "relief_m", "resolution_m"), [(200.0, 60.0, 1.0), (300.0, 25.0, 2.5)])
def test_extent_relief_and_resolution(size_m: float, relief_m: float, resolution_m: float) -> None:
    emap = generate_terrain(seed=5, size_m=size_m, relief_m=relief_m, resolution_m=resolution_m)
    assert emap.size_m == (size_m, size_m)
    assert emap.resolution_m == resolution_m
    assert emap.z_min == 0.0
    assert emap.z_max == pytest.approx(relief_m, abs=1e-3)


def test_default_terrain_is_shipped_at_the_papers_scale() -> None:
    # That it equals generate_terrain() at DEFAULT_SEED bit for bit is checked through the CLI
    # (tests/terrains/test_cli.py), which generates it once.
    shipped = default_terrain()
    assert shipped.size_m == (820.0, 820.0) and shipped.resolution_m == 1.0
    assert shipped is default_terrain()  # cached


def test_default_terrain_looks_like_the_papers_hills() -> None:
    emap = default_terrain()
    # The paper: about 60 m of relief, mean terrain z 18.41 m: most relief sits low.
    assert emap.z_max - emap.z_min == pytest.approx(60.0, abs=1e-3)
    assert 12.0 < emap.z_mean < 26.0
    slope_deg = np.degrees(emap.slope_rad)
    # Steep enough that a path 5-15 m above the ground must weave, not cliffs everywhere.
    assert 10.0 < np.median(slope_deg) < 30.0
    assert np.percentile(slope_deg, 99) > 30.0
    # Hills, not white noise: neighbouring nodes are strongly correlated.
    z = emap.elevations - emap.z_mean
    assert np.corrcoef(z[:, :-1].ravel(), z[:, 1:].ravel())[0, 1] > 0.99
    # Valleys and peaks: a 20 m x 20 m-scale spread of local minima and maxima across the map.
    blocks = emap.elevations[:800, :800].reshape(8, 100, 8, 100)
    spread = blocks.max(axis=(1, 3)) - blocks.min(axis=(1, 3))
    assert np.median(spread) > 10.0


def test_gradient_noise_is_zero_on_lattice_nodes_and_bounded() -> None:
    u, v = np.meshgrid(np.arange(-3.0, 4.0), np.arange(-2.0, 5.0))
    assert np.all(gradient_noise(u, v, salt=7) == 0.0)
    rng = np.random.default_rng(0)
    w = gradient_noise(rng.random(10_000) * 50, rng.random(10_000) * 50, salt=7)
    assert np.abs(w).max() <= 1.0 and w.std() > 0.1


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"size_m": -5.0}, "size_m"),
        ({"relief_m": 0.0}, "relief_m"),
        ({"resolution_m": float("nan")}, "resolution_m"),
        ({"resolution_m": 0.05}, "over the limit"),
        ({"seed": -1}, "seed"),
        ({"size_m": 0.4}, "smaller than one cell"),
        ({"feature_m": -360.0}, "feature_m"),
    ],
)
def test_bad_arguments(kwargs: dict, match: str) -> None:
    with pytest.raises(NoeError, match=match):
        generate_terrain(**kwargs)


def test_every_length_times_k_gives_the_same_terrain_k_times_larger() -> None:
    """Size, grid, feature and relief times 10: a true-size map is the small one scaled up."""
    small = generate_terrain(seed=3, size_m=200.0, relief_m=20.0, resolution_m=2.0, feature_m=90.0)
    large = generate_terrain(seed=3, size_m=2000.0, relief_m=200.0, resolution_m=20.0, feature_m=900.0)
    assert large.shape == small.shape
    assert np.abs(large.elevations - 10 * small.elevations).max() <= 10 * 2.0**-10
