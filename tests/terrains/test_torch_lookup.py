"""The differentiable torch lookup: the same heights as numpy, the right gradient."""

from __future__ import annotations

import numpy as np
import torch

from terrains import elevation_torch


def test_matches_numpy_inside_and_outside(small_terrain) -> None:
    rng = np.random.default_rng(3)
    x = rng.uniform(-20.0, 140.0, 5000)
    y = rng.uniform(-20.0, 140.0, 5000)
    grid = torch.tensor(small_terrain.elevations)
    z = elevation_torch(grid, small_terrain.resolution_m, torch.from_numpy(x), torch.from_numpy(y))
    np.testing.assert_allclose(z.numpy(), small_terrain.elevation(x, y), rtol=1e-6, atol=1e-5)


def test_gradient_matches_finite_differences(small_terrain) -> None:
    grid = torch.tensor(small_terrain.elevations).double()
    rng = np.random.default_rng(4)
    # keep away from node lines, where bilinear is only piecewise smooth
    x = torch.tensor(np.floor(rng.uniform(1, 118, 50)) + rng.uniform(0.1, 0.9, 50), requires_grad=True)
    y = torch.tensor(np.floor(rng.uniform(1, 118, 50)) + rng.uniform(0.1, 0.9, 50), requires_grad=True)
    assert torch.autograd.gradcheck(lambda a, b: elevation_torch(grid, 1.0, a, b), (x, y), eps=1e-6, atol=1e-5)
    z = elevation_torch(grid, 1.0, x, y).sum()
    (gx, gy) = torch.autograd.grad(z, (x, y))
    h = 1e-4
    fd_x = (small_terrain.elevation(x.detach().numpy() + h, y.detach().numpy())
            - small_terrain.elevation(x.detach().numpy() - h, y.detach().numpy())) / (2 * h)
    np.testing.assert_allclose(gx.numpy(), fd_x, atol=2e-3)
    assert gy.abs().sum() > 0


def test_batched_shapes_and_clamped_gradient(small_terrain) -> None:
    grid = torch.tensor(small_terrain.elevations)
    x = torch.full((4, 3, 10), 200.0, requires_grad=True)  # east of the map: clamped
    y = torch.full((4, 3, 10), 60.5, requires_grad=True)
    z = elevation_torch(grid, 1.0, x, y)
    assert z.shape == (4, 3, 10)
    gx, gy = torch.autograd.grad(z.sum(), (x, y))
    assert torch.all(gx == 0) and torch.any(gy != 0)
