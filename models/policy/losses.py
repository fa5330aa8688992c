"""The paper's six-term training objective (Section 3.3), and a seventh for the vehicle's limits, as
plain functions of tensors.

    L = k_bc L_bc + k_c L_c + k_alt L_alt + k_depth L_depth + k_terrain L_terrain + k_elevation L_elevation
        + k_flyability L_flyability

- ``relaxed_wta`` (L_bc): the relaxed winner-takes-all of Loquercio et al. 2021 on x, y ("ours")
  or on x, y, z ("bc"), in the yaw frame, against the expert's next N_T positions.
- ``l_collision`` (L_c): MSE between the predicted cost of each mode and the ground-truth cost of
  the *predicted* path in world coordinates (``terrains.CollisionCost``, no gradient through it).
- ``l_altitude`` (L_alt): MSE between the elevation head and the ground truth at the predicted
  waypoints, ``Elevation(x, y) - z_vehicle`` (the head's reference, see ``models.policy.network``); the
  target is detached, so this term trains the head and not the path.
- ``l_depth`` (L_depth): MSE of the scaled log depth image.
- ``l_terrain`` (L_terrain): ``ReLU(Elevation(x, y) - z)``, mean over every waypoint of every mode
  (and, with ``TrainConfig.terrain_samples_per_segment``, over points inside the path's segments).
- ``l_elevation`` (L_elevation): ``(z - (dz_des + Elevation(x, y)))^2``, the same mean.
- ``l_flyability`` (L_flyability, "ours" only; k = 0 by default, the paper's six terms): the mean
  over the segments of every mode's path (vehicle, then its waypoints) of the metres by which a
  segment breaks the Dubins airplane's limits (:func:`limit_excess`). A segment has a positive
  excess exactly where the evaluation counts it dynamically infeasible
  (``models.evaluation.metrics.dynamic_infeasible_share``), so the term trains against what the
  paper names as its limitation. It is a hinge, not squared: the count is one per segment however
  slightly it breaks a limit, so a small excess gets the same pull as a large one.

With ``TrainConfig.clearance_radius_m`` r > 0 L_terrain and L_elevation measure height above the terrain
dilated by a disc of radius r (``LossTerrain.floor``): the highest ground within r, so the
clearance grows with the slope; L_altitude and L_c keep the true ground.

L_terrain and L_elevation look the terrain up differentiably in x and y (``terrains.elevation_torch``,
bilinear), so they move the waypoints' x, y as well as z, unless ``TrainConfig.stop_gradient_xy``
detaches the lookup: then they refine z only and x, y follow L_bc alone (the paper: "BC identifies
the modes, self-supervision refines within them"). BC drops them and imitates z instead.
Means are over every element (batch, modes, waypoints, pixels), so the paper's weights keep
their meaning whatever the batch size.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import cast

import numpy as np
import torch
from torch import Tensor

from terrains import ElevationMap, elevation_torch
from terrains.collision import CollisionCost
from terrains.errors import NoeError

from ..config import ExpertConfig, Method, TrainConfig
from .network import PolicyOutput

LOSS_TERMS = ("bc", "collision", "altitude", "depth", "terrain", "elevation", "flyability")
"""Names of the terms, as in ``LossWeights`` and the training CSV."""
LIMIT_TOLERANCE = 1e-6
"""Relative slack on each limit, the evaluation's: a segment flown exactly at a limit keeps it."""
SAFE_LENGTH_M = 1e-6
"""Added in quadrature to lengths that are divided by or differentiated, so that a repeated point
gives a finite value and gradient (its effect on a length is at most this)."""


def yaw_frame_to_world(local: Tensor, position: Tensor, yaw: Tensor) -> Tensor:
    """Yaw-frame points (B, ..., 3) of poses ``position`` (B, 3), ``yaw`` (B,) to world (B, ..., 3)."""
    shape = (-1,) + (1,) * (local.dim() - 2)
    c, s = torch.cos(yaw).view(shape), torch.sin(yaw).view(shape)
    x, y, z = local.unbind(-1)
    world = torch.stack([c * x - s * y, s * x + c * y, z], dim=-1)
    return world + position.view(position.shape[0], *shape[1:], 3)


def relaxed_wta(pred: Tensor, label: Tensor, epsilon: float) -> Tensor:
    """Relaxed winner-takes-all of ``pred`` (B, M, N, D) against one expert path ``label`` (B, N, D).

    Per sample, the mode closest to the expert (MSE) gets weight ``1 - epsilon`` and every other
    mode ``epsilon / (M - 1)``; the weighted losses are averaged over modes and batch. The small
    weight keeps the losing modes trained, so none of them dies.
    """
    M = pred.shape[1]
    mode_loss = (pred - label.unsqueeze(1)).square().mean(dim=(2, 3))  # (B, M)
    winner = mode_loss.argmin(dim=1)  # (B,)
    weights = torch.full_like(mode_loss, epsilon / max(M - 1, 1))
    weights.scatter_(1, winner.unsqueeze(1), 1.0 - epsilon if M > 1 else 1.0)
    return (weights * mode_loss).mean()


def l_collision(pred_cost: Tensor, true_cost: Tensor) -> Tensor:
    """MSE between predicted (B, M) and ground-truth (B, M) collision costs."""
    return (pred_cost - true_cost).square().mean()


def l_altitude(pred_elevation: Tensor, true_elevation: Tensor) -> Tensor:
    """MSE between the elevation head (B, M, N) and the terrain below the predicted waypoints."""
    return (pred_elevation - true_elevation).square().mean()


def l_depth(pred_log_depth: Tensor, true_log_depth: Tensor) -> Tensor:
    """MSE of the scaled log depth images (B, 1, H, W)."""
    return (pred_log_depth - true_log_depth).square().mean()


def depth_objective(pred_log_depth: Tensor, target_log_depth: Tensor, config: TrainConfig) -> dict[str, Tensor]:
    """The depth stage's objective: L_depth alone (weighted under ``"total"``)."""
    depth = l_depth(pred_log_depth, target_log_depth)
    return {"depth": depth, "total": config.loss_weights.depth * depth}


def l_terrain(z: Tensor, ground: Tensor) -> Tensor:
    """Mean penetration ``ReLU(Elevation(x, y) - z)``: zero unless a waypoint is underground."""
    return torch.relu(ground - z).mean()


def l_elevation(z: Tensor, ground: Tensor, dz_des_m: float) -> Tensor:
    """Mean ``(z - (dz_des + Elevation(x, y)))^2``: pulls each waypoint to ``dz_des`` above ground."""
    return (z - (dz_des_m + ground)).square().mean()


def _length(v: Tensor) -> Tensor:
    """Length of the vectors ``v`` (..., D), never zero (:data:`SAFE_LENGTH_M`)."""
    return (v.square().sum(dim=-1) + SAFE_LENGTH_M**2).sqrt()


def limit_excess(points: Tensor, vehicle: ExpertConfig) -> Tensor:
    """(..., S) metres by which each segment of the polylines ``points`` (..., S + 1, 3) breaks the
    vehicle's limits, as ``models.evaluation.metrics.dynamic_infeasible_share`` counts them; zero
    where the segment keeps them.

    Segment i runs from point i to i + 1. Its climb excess is the height it gains beyond what the
    climb limit allows over its horizontal length, ``ReLU(dz - tan(climb) h)`` (and the same for
    descent), which is positive exactly where its flight-path angle is over the limit. Its turn
    shortfall (from the second segment on) is ``R - r`` where the radius r of the horizontal circle
    through points i - 1, i, i + 1 is under the minimum turn radius R, and R where the three points
    reverse on one line, as the evaluation counts a reversal. Rotations about z and translations
    leave it unchanged, so the policy's yaw frame gives the world's values.
    """
    d = points[..., 1:, :] - points[..., :-1, :]  # (..., S, 3)
    h = _length(d[..., :2])
    climb, descent = (math.tan(min(limit * (1 + LIMIT_TOLERANCE), math.pi / 2))
                      for limit in (vehicle.max_climb_rad, vehicle.descent_limit_rad))
    excess = torch.relu(d[..., 2] - climb * h) + torch.relu(-d[..., 2] - descent * h)
    if points.shape[-2] < 3:
        return excess
    a, b, c = points[..., :-2, :2], points[..., 1:-1, :2], points[..., 2:, :2]
    ab, bc, ca = _length(b - a), _length(c - b), _length(a - c)
    u, v = b - a, c - a
    cross = (u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]).abs()
    radius = vehicle.turn_radius_m * (1 - LIMIT_TOLERANCE)
    tightness = 2.0 * radius * cross / (ab * bc * ca)  # R / r: over 1 where the turn is too tight
    shortfall = radius * torch.relu(tightness - 1) / tightness.clamp(min=1.0)  # R - r where r < R
    reversal = (cross <= 1e-12 * ab * bc) & (ca < torch.maximum(ab, bc))
    shortfall = torch.where(reversal, torch.full_like(shortfall, radius), shortfall)
    return excess + torch.cat([torch.zeros_like(shortfall[..., :1]), shortfall], dim=-1)


def l_flyability(waypoints: Tensor, vehicle: ExpertConfig) -> Tensor:
    """Mean :func:`limit_excess` over every segment of every mode's path: the vehicle (the yaw
    frame's origin) to the first of ``waypoints`` (B, M, N, 3), then waypoint to waypoint."""
    start = waypoints.new_zeros(waypoints.shape[:-2] + (1, 3))
    return limit_excess(torch.cat([start, waypoints], dim=-2), vehicle).mean()


def segment_points(world: Tensor, position: Tensor, k: int) -> Tensor:
    """(B, M, N k, 3) points at fractions j / (k + 1), j = 1..k, inside each straight segment of the
    paths ``world`` (B, M, N, 3) flown from ``position`` (B, 3): vehicle to first waypoint, then
    waypoint to waypoint."""
    B, M, N, _ = world.shape
    start = position.view(B, 1, 1, 3).expand(B, M, 1, 3)
    a = torch.cat([start, world[:, :, :-1]], dim=2)  # (B, M, N, 3) segment starts
    t = torch.arange(1, k + 1, dtype=world.dtype, device=world.device) / (k + 1)  # (k,)
    points = a.unsqueeze(3) + t.view(1, 1, 1, k, 1) * (world - a).unsqueeze(3)  # (B, M, N, k, 3)
    return points.reshape(B, M, N * k, 3)


@dataclass
class LossTerrain:
    """The terrains as the losses need them: torch grids for lookups and the collision costs, and
    the vehicle whose limits L_flyability keeps.

    A batch may mix samples of several terrains (``models.data.dataset.MultiTerrainDataset``):
    ``terrain_index`` (B,) names each sample's, and its points are looked up on that one.
    """

    elevations: list[Tensor]
    """(ny, nx) heights per terrain, float32, on the training device."""
    resolution_m: list[float]
    """Grid spacing per terrain in metres."""
    collision: list[CollisionCost]
    """Ground-truth collision cost per world point, per terrain (numpy, no gradient)."""
    floors: list[Tensor] | None = None
    """(ny, nx) per terrain: the highest ground within the clearance radius (``dilated``), what
    L_elevation and L_terrain clear; None: the elevations themselves (radius 0)."""
    vehicle: ExpertConfig = field(default_factory=ExpertConfig)
    """The Dubins airplane the data's expert flew (``NoeConfig.expert``): its turn radius and climb
    and descent limits."""

    @classmethod
    def of(cls, emaps: ElevationMap | Sequence[ElevationMap], device: torch.device | str = "cpu",
           clearance_radius_m: float = 0.0, vehicle: ExpertConfig | None = None) -> LossTerrain:
        emaps = [emaps] if isinstance(emaps, ElevationMap) else list(emaps)
        grids = [torch.tensor(np.array(e.elevations), dtype=torch.float32, device=device) for e in emaps]
        floors = None
        if clearance_radius_m > 0:
            floors = [torch.tensor(dilated(np.asarray(e.elevations), e.resolution_m, clearance_radius_m),
                                   dtype=torch.float32, device=device) for e in emaps]
        return cls(grids, [e.resolution_m for e in emaps], [CollisionCost(e) for e in emaps], floors,
                   vehicle or ExpertConfig())

    def _per_terrain(self, terrain_index: Tensor | None) -> list[tuple[int, Tensor | None]]:
        """(terrain, the batch rows on it; None: all rows) for each terrain the batch touches."""
        if terrain_index is None:
            return [(0, None)]
        low, high = int(terrain_index.min()), int(terrain_index.max())
        if low < 0 or high >= len(self.elevations):
            raise NoeError(f"a sample names terrain {low if low < 0 else high}, the losses hold {len(self.elevations)}")
        if len(self.elevations) == 1:
            return [(0, None)]
        return [(int(k), terrain_index == k) for k in terrain_index.unique()]

    def ground(self, world: Tensor, terrain_index: Tensor | None = None) -> Tensor:
        """Differentiable ``Elevation(x, y)`` under world points (B, ..., 3), shape (B, ...), each
        sample's on its terrain (``terrain_index`` (B,); None: the first)."""
        return self._lookup(self.elevations, world, terrain_index)

    def floor(self, world: Tensor, terrain_index: Tensor | None = None) -> Tensor:
        """Like :meth:`ground`, on the dilated terrain: the height L_elevation and L_terrain clear."""
        return self._lookup(self.elevations if self.floors is None else self.floors, world, terrain_index)

    def _lookup(self, grids: list[Tensor], world: Tensor, terrain_index: Tensor | None) -> Tensor:
        out = world.new_zeros(world.shape[:-1])
        for k, rows in self._per_terrain(terrain_index):
            points = world if rows is None else world[rows]
            heights = elevation_torch(grids[k], self.resolution_m[k], points[..., 0], points[..., 1])
            if rows is None:
                return heights
            out[rows] = heights
        return out

    def path_cost(self, world: Tensor, terrain_index: Tensor | None = None) -> Tensor:
        """Ground-truth collision cost of each path (B, M, N, 3): the mean over its waypoints, (B, M)."""
        points = world.detach().cpu().numpy().astype(np.float64)
        if not np.isfinite(points).all():
            raise NoeError("training diverged: predicted waypoints are not finite (try a lower learning rate)")
        cost = np.zeros(points.shape[:-1])
        for k, rows in self._per_terrain(terrain_index):
            at = slice(None) if rows is None else rows.cpu().numpy()
            cost[at] = np.asarray(self.collision[k].cost(points[at].reshape(-1, 3))).reshape(points[at].shape[:-1])
        return torch.as_tensor(cost, dtype=torch.float32).mean(dim=-1).to(world.device)


def dilated(elevations: np.ndarray, resolution_m: float, radius_m: float) -> np.ndarray:
    """The highest node within ``radius_m`` (horizontally) of each node: the grid dilated by a disc."""
    from scipy.ndimage import maximum_filter

    reach = int(radius_m / resolution_m)
    di, dj = np.mgrid[-reach:reach + 1, -reach:reach + 1]
    return maximum_filter(elevations, footprint=(di**2 + dj**2) * resolution_m**2 <= radius_m**2, mode="nearest")


def objective(out: PolicyOutput, batch: dict[str, Tensor], terrain: LossTerrain, method: Method,
              config: TrainConfig) -> dict[str, Tensor]:
    """Each weighted-in term (unweighted) and their weighted sum under ``"total"``."""
    world = yaw_frame_to_world(out.waypoints, batch["position"], batch["yaw"])  # (B, M, N, 3)
    on = batch.get("terrain_index")  # (B,) each sample's terrain; absent: the one terrain
    ground = terrain.ground(world, on)  # (B, M, N)
    dims = 2 if method == "ours" else 3
    terms = {
        "bc": relaxed_wta(out.waypoints[..., :dims], batch["label"][..., :dims], config.wta_epsilon),
        "collision": l_collision(out.cost, terrain.path_cost(world, on)),
        "altitude": l_altitude(out.elevation, ground.detach() - batch["position"][:, 2, None, None]),
        "depth": l_depth(out.log_depth, batch["log_depth"]),
    }
    if method == "ours":
        stop = config.stop_gradient_xy
        floor = ground if terrain.floors is None else terrain.floor(world, on)  # (B, M, N) the height to clear
        terms["elevation"] = l_elevation(world[..., 2], floor.detach() if stop else floor, config.dz_des_m)
        z, under = world[..., 2], floor
        if config.terrain_samples_per_segment:
            inside = segment_points(world, batch["position"], config.terrain_samples_per_segment)  # (B, M, N k, 3)
            z, under = torch.cat([z, inside[..., 2]], dim=-1), torch.cat([floor, terrain.floor(inside, on)], dim=-1)
        terms["terrain"] = l_terrain(z, under.detach() if stop else under)
        terms["flyability"] = l_flyability(out.waypoints, terrain.vehicle)
    weights = config.loss_weights
    terms["total"] = cast(Tensor, sum(getattr(weights, name) * value for name, value in terms.items()))
    return terms
