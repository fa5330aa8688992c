"""The elevation layers, Euclidean (sphere-swept) against brute force, and vertical."""

from __future__ import annotations

import numpy as np
import pytest

from terrains import ElevationLayers, ElevationMap, NoeError, clearance_layer


def brute_force_layer(emap: ElevationMap, d: float) -> np.ndarray:
    """Max over every node q (beyond the border: the clamped terrain) within d of h(q) + sqrt(d^2 - r^2)."""
    ny, nx = emap.shape
    res = emap.resolution_m
    reach = int(np.floor(d / res))
    out = np.empty((ny, nx))
    for i in range(ny):
        for j in range(nx):
            best = -np.inf
            for qi in range(i - reach, i + reach + 1):
                for qj in range(j - reach, j + reach + 1):
                    r2 = ((qi - i) ** 2 + (qj - j) ** 2) * res * res
                    if r2 <= d * d:
                        h = emap.elevations[min(max(qi, 0), ny - 1), min(max(qj, 0), nx - 1)]
                        best = max(best, h + np.sqrt(d * d - r2))
            out[i, j] = best
    return out


def test_euclidean_layer_matches_brute_force() -> None:
    rng = np.random.default_rng(0)
    emap = ElevationMap(rng.uniform(0.0, 6.0, (9, 11)).astype(np.float32), 0.5)
    layer = clearance_layer(emap, 1.7, "euclidean")
    np.testing.assert_allclose(layer.elevations, brute_force_layer(emap, 1.7), atol=1e-5)


def test_euclidean_keeps_true_clearance_on_a_slope() -> None:
    x = np.arange(41) * 1.0
    emap = ElevationMap(np.tile(x, (41, 1)).astype(np.float32), 1.0)  # a 45-degree ramp east
    euclid = clearance_layer(emap, 5.0, "euclidean")
    vertical = clearance_layer(emap, 5.0, "vertical")
    assert np.all(euclid.elevations >= vertical.elevations - 1e-6)
    # on a 45-degree plane the sphere sweep lifts the layer to d / cos(45 deg) above the ground
    assert euclid.elevations[20, 20] - emap.elevations[20, 20] == pytest.approx(5.0 * np.sqrt(2), abs=0.1)


def test_layers_contain_and_middle(flat_terrain) -> None:
    layers = ElevationLayers.build(flat_terrain, 5.0, 15.0)
    assert layers.middle(50.0, 50.0) == pytest.approx(20.0)
    inside = layers.contains(np.array([50.0, 50.0, 50.0, 150.0]), np.full(4, 50.0), np.array([16.0, 14.0, 26.0, 20.0]))
    np.testing.assert_array_equal(inside, [True, False, False, False])
    with pytest.raises(NoeError, match="below max clearance"):
        ElevationLayers.build(flat_terrain, 15.0, 5.0)
