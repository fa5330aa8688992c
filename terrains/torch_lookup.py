"""``Elevation_T(x, y)`` in torch, differentiable in x and y, for the training losses.

The same bilinear interpolation and border clamping as :meth:`ElevationMap.elevation`: the
losses ``L_terrain = ReLU(Elevation(x, y) - z)`` and ``L_elevation`` push predicted waypoints
along the terrain's gradient, which this lookup carries back to (x, y). Outside the map the
clamp makes the gradient zero along the clamped axis, as for a flat apron around the terrain.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch


def elevation_torch(elevations: torch.Tensor, resolution_m: float, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Bilinear heights at metric (x, y) of any shape, clamped to the map; grads flow to x and y."""
    import torch  # here, not at module level: ``import terrains`` stays light for the CLI

    ny, nx = elevations.shape
    u = torch.clamp(x / resolution_m, 0.0, nx - 1)
    v = torch.clamp(y / resolution_m, 0.0, ny - 1)
    j0 = torch.clamp(u.detach().floor().long(), max=nx - 2)
    i0 = torch.clamp(v.detach().floor().long(), max=ny - 2)
    fu = u - j0.to(u.dtype)
    fv = v - i0.to(v.dtype)
    flat = elevations.reshape(-1).to(u.dtype)
    k = i0 * nx + j0
    z00 = flat[k]
    z01 = flat[k + 1]
    z10 = flat[k + nx]
    z11 = flat[k + nx + 1]
    return (z00 + (z01 - z00) * fu) * (1.0 - fv) + (z10 + (z11 - z10) * fu) * fv
