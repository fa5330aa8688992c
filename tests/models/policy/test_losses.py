"""The loss terms: values against hand computations, and where each term's gradient goes."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from models.config import ExpertConfig, LossWeights, TrainConfig
from models.evaluation.metrics import dynamic_infeasible_share
from models.policy.losses import (
    LOSS_TERMS,
    LossTerrain,
    dilated,
    l_elevation,
    l_flyability,
    l_terrain,
    limit_excess,
    objective,
    relaxed_wta,
    segment_points,
    yaw_frame_to_world,
)
from models.policy.network import PolicyOutput
from terrains.camera import yaw_frame_to_world as yaw_frame_to_world_np
from terrains.errors import NoeError


def test_relaxed_wta_matches_hand_computation():
    label = torch.zeros(2, 1, 2)
    # sample 0: mode MSEs 0.5, 2, 5 (mode 0 wins); sample 1: 2, 0.5, 5 (mode 1 wins)
    pred = torch.tensor([[[[1.0, 0.0]], [[0.0, 2.0]], [[3.0, 1.0]]],
                         [[[0.0, 2.0]], [[1.0, 0.0]], [[3.0, 1.0]]]])
    per_sample = (0.95 * 0.5 + 0.025 * 2.0 + 0.025 * 5.0) / 3  # weights 1 - eps, eps / (M - 1)
    assert relaxed_wta(pred, label, 0.05).item() == pytest.approx(per_sample, rel=1e-6)


def test_relaxed_wta_gives_the_winner_most_of_the_gradient():
    label = torch.zeros(1, 1, 2)
    pred = torch.tensor([[[[1.0, 0.0]], [[2.0, 0.0]], [[-2.0, 0.0]]]], requires_grad=True)
    relaxed_wta(pred, label, 0.05).backward()
    gx = pred.grad[0, :, 0, 0]
    # d/dp of w * p^2 / 2 / 3 is w * p / 3: the winner (mode 0) has w = 0.95, the others 0.025
    assert gx.tolist() == pytest.approx([0.95 / 3, 0.025 * 2 / 3, -0.025 * 2 / 3], rel=1e-5)


def test_yaw_frame_to_world_matches_the_numpy_convention():
    rng = np.random.default_rng(1)
    local, pos, yaw = rng.normal(size=(2, 3, 4, 3)), rng.normal(size=(2, 3)), rng.uniform(-3, 3, 2)
    got = yaw_frame_to_world(torch.tensor(local), torch.tensor(pos), torch.tensor(yaw)).numpy()
    for b in range(2):
        assert np.allclose(got[b], yaw_frame_to_world_np(local[b], pos[b], yaw[b]))


def test_terrain_loss_is_zero_above_ground_and_pushes_up_below():
    ground = torch.tensor([10.0, 10.0])
    z = torch.tensor([12.0, 7.0], requires_grad=True)
    loss = l_terrain(z, ground)
    loss.backward()
    assert loss.item() == pytest.approx(1.5)  # (0 + 3) / 2
    assert z.grad.tolist() == [0.0, -0.5]  # only the buried point is pushed, upward


def test_elevation_loss_pulls_z_to_dz_des_above_the_terrain(small_terrain):
    terrain = LossTerrain.of(small_terrain)
    xy = torch.tensor([[30.0, 40.0], [70.0, 70.0], [90.0, 20.0]])
    z = torch.tensor([60.0, 2.0, 25.0], requires_grad=True)
    opt = torch.optim.SGD([z], lr=0.2)
    for _ in range(60):
        ground = terrain.ground(torch.cat([xy, z[:, None]], dim=1))
        opt.zero_grad()
        l_elevation(z, ground, 6.0).backward()
        opt.step()
    expected = np.asarray(small_terrain.elevation(xy[:, 0].numpy(), xy[:, 1].numpy())) + 6.0
    assert np.allclose(z.detach().numpy(), expected, atol=0.02)  # from 34, 13 and 14 m away


def _output(B: int = 2, M: int = 3, N: int = 4, H: int = 8) -> PolicyOutput:
    torch.manual_seed(0)
    waypoints = torch.cumsum(torch.full((B, M, N, 3), 3.0), dim=2) * torch.tensor([1.0, 0.3, -0.5])
    return PolicyOutput(
        log_depth=torch.rand(B, 1, H, H).requires_grad_(),
        waypoints=(waypoints + torch.randn(B, M, N, 3)).requires_grad_(),
        cost=torch.rand(B, M).requires_grad_(),
        elevation=torch.randn(B, M, N).requires_grad_(),
    )


def _batch(B: int = 2, N: int = 4, H: int = 8) -> dict[str, torch.Tensor]:
    return {
        "log_depth": torch.full((B, 1, H, H), 0.3),
        "label": torch.cumsum(torch.full((B, N, 3), 3.0), dim=1) * torch.tensor([1.0, 0.0, 0.1]),
        "position": torch.tensor([[40.0, 50.0, 30.0], [60.0, 45.0, 25.0]])[:B],
        "yaw": torch.tensor([0.3, -2.0])[:B],
    }


@pytest.mark.parametrize("method", ["ours", "bc"])
def test_each_term_reaches_exactly_its_outputs(small_terrain, method):
    terrain, cfg = LossTerrain.of(small_terrain), TrainConfig()
    expected = {  # term -> outputs that must receive a gradient (all others must not)
        "bc": {"waypoints"}, "collision": {"cost"}, "altitude": {"elevation"}, "depth": {"log_depth"},
        "terrain": {"waypoints"}, "elevation": {"waypoints"}, "flyability": {"waypoints"},
    }
    out = _output()
    # bury one waypoint so that the terrain term is active
    with torch.no_grad():
        out.waypoints[0, 0, 0, 2] = -40.0
    terms = objective(out, _batch(), terrain, method, cfg)
    assert set(terms) == (set(LOSS_TERMS) if method == "ours" else {"bc", "collision", "altitude", "depth"}) | {"total"}
    for name, value in terms.items():
        if name == "total":
            continue
        grads = torch.autograd.grad(value, list(out), allow_unused=True, retain_graph=True)
        reached = {field for field, g in zip(PolicyOutput._fields, grads, strict=True) if g is not None and g.abs().sum() > 0}
        assert reached == expected[name], name
        if name == "bc":
            z_grad = grads[1][..., 2].abs().sum().item()
            assert (z_grad > 0) == (method == "bc")  # ours imitates x, y only; bc also z


@pytest.mark.parametrize("stop_gradient", [False, True])
def test_stop_gradient_lets_the_terrain_terms_move_z_and_not_x_y(small_terrain, stop_gradient):
    terrain, cfg = LossTerrain.of(small_terrain), TrainConfig(stop_gradient_xy=stop_gradient)
    out = _output()
    with torch.no_grad():
        out.waypoints[0, 0, 0, 2] = -40.0  # buried: the terrain term is active
    terms = objective(out, _batch(), terrain, "ours", cfg)
    for name in ("terrain", "elevation"):
        (grad,) = torch.autograd.grad(terms[name], [out.waypoints], retain_graph=True)
        assert grad[..., 2].abs().sum() > 0, name  # z is always refined
        planar = grad[..., :2].abs().sum().item()
        assert (planar == 0.0) == stop_gradient, name  # x, y only through the terrain's slope
    base = objective(out, _batch(), terrain, "ours", TrainConfig())
    assert all(torch.equal(terms[k], base[k]) for k in terms)  # the values are the same either way


def test_segment_points_lie_on_the_flown_segments():
    world = torch.tensor([[[[10.0, 0, 4], [20.0, 0, 8]]]])  # B = M = 1, two waypoints
    points = segment_points(world, torch.tensor([[0.0, 0, 0]]), 3)
    expected = [[2.5, 0, 1], [5, 0, 2], [7.5, 0, 3], [12.5, 0, 5], [15, 0, 6], [17.5, 0, 7]]
    assert points.shape == (1, 1, 6, 3) and torch.allclose(points[0, 0], torch.tensor(expected))


def test_terrain_term_sees_a_ridge_between_waypoints(small_terrain):
    """Waypoints above ground on both sides of the 30 m hill but a segment through it: only the
    segment samples see the collision, and they push the two waypoints' z up."""
    terrain = LossTerrain.of(small_terrain)
    out = _output(B=1, M=1, N=2)
    position = torch.tensor([[62.0, 84.0, 14.0]])
    with torch.no_grad():
        out.waypoints.copy_(torch.tensor([[[[4.0, 0, 0], [40.0, 0, 0]]]]))  # yaw 0: (66, 84, 14), (102, 84, 14)
    batch = {**_batch(B=1, N=2), "position": position, "yaw": torch.zeros(1)}
    plain = objective(out, batch, terrain, "ours", TrainConfig(stop_gradient_xy=True))
    dense = objective(out, batch, terrain, "ours", TrainConfig(stop_gradient_xy=True, terrain_samples_per_segment=8))
    assert plain["terrain"].item() == 0.0 and dense["terrain"].item() > 0.0
    (grad,) = torch.autograd.grad(dense["terrain"], [out.waypoints])
    assert (grad[0, 0, :, 2] < 0).all() and grad[..., :2].abs().sum() == 0  # up, and not sideways


def test_elevation_is_the_squared_error_to_dz_des_above_the_ground():
    """Hand computation: errors -2 (below dz_des) and +1 (above) count alike, (4 + 1) / 2, and the
    best constant z over two equally likely grounds is dz_des above their mean."""
    ground = torch.tensor([0.0, 3.0])
    assert l_elevation(torch.tensor([2.0, 8.0]), ground, 4.0).item() == pytest.approx((4 + 1) / 2)
    heights = torch.linspace(0.0, 10.0, 1001)
    best = heights[torch.stack([l_elevation(h.expand(2), ground, 4.0) for h in heights]).argmin()].item()
    assert best == pytest.approx(4.0 + 1.5, abs=6e-3)


def test_total_is_the_weighted_sum(small_terrain):
    cfg = TrainConfig()
    terms = objective(_output(), _batch(), LossTerrain.of(small_terrain), "ours", cfg)
    w = cfg.loss_weights
    expected = sum(getattr(w, name) * terms[name].item() for name in LOSS_TERMS)
    assert terms["total"].item() == pytest.approx(expected, rel=1e-5)


def test_collision_label_is_the_cost_of_the_predicted_path(small_terrain):
    terrain = LossTerrain.of(small_terrain)
    xy = torch.tensor([[50.0, 50.0], [55.0, 50.0]])
    ground = torch.tensor(np.asarray(small_terrain.elevation(xy[:, 0].numpy(), xy[:, 1].numpy())), dtype=torch.float32)
    buried = torch.cat([xy, (ground - 1.0)[:, None]], dim=1)
    high = torch.cat([xy, (ground + 40.0)[:, None]], dim=1)
    cost = terrain.path_cost(torch.stack([buried, high])[None])  # (1, 2 modes, 2 waypoints, 3)
    assert cost.tolist() == [[4.0, 0.0]]
    assert not math.isnan(cost.sum().item())


def test_a_batch_of_two_terrains_looks_each_sample_up_on_its_own(small_terrain, flat_terrain):
    """``terrain_index`` picks each sample's terrain for the lookups, the gradients and the collision cost."""
    mixed = LossTerrain.of([small_terrain, flat_terrain])
    world = torch.tensor([[[50.0, 50.0, 30.0]], [[50.0, 50.0, 30.0]], [[70.0, 70.0, 5.0]]], requires_grad=True)
    index = torch.tensor([0, 1, 0])
    ground = mixed.ground(world, index)
    hills = np.asarray(small_terrain.elevation(np.array([50.0, 70.0]), np.array([50.0, 70.0])))
    np.testing.assert_allclose(ground.detach().numpy()[:, 0], [hills[0], 10.0, hills[1]], atol=1e-4)
    ground.sum().backward()
    assert world.grad[1].abs().sum() == 0  # flat ground: no slope
    assert world.grad[0, 0, :2].abs().sum() > 0 and world.grad[:, :, 2].abs().sum() == 0
    cost = mixed.path_cost(world.detach()[:, None], index)  # (3 samples, 1 mode)
    single = [LossTerrain.of(t).path_cost(world.detach()[k:k + 1, None])
              for k, t in enumerate([small_terrain, flat_terrain, small_terrain])]
    assert cost[:, 0].tolist() == [float(c) for c in single]
    assert cost[2, 0] > 0 and cost[1, 0] == 0  # buried in the hills; 20 m over the flat ground
    with pytest.raises(NoeError, match="names terrain 2"):
        mixed.ground(world, torch.tensor([0, 2, 0]))


def test_dilated_is_the_highest_node_within_the_radius():
    grid = np.zeros((21, 21), dtype=np.float32)
    grid[10, 10] = 5.0
    out = dilated(grid, 1.0, 3.0)
    rows, cols = np.mgrid[:21, :21]
    within = np.hypot(rows - 10, cols - 10) <= 3.0  # (10, 13) and (12, 12) in, (13, 11) out
    assert np.array_equal(out == 5.0, within) and (out[~within] == 0).all()
    coarse = dilated(grid, 2.0, 3.0)  # nodes 2 m apart: the neighbours at 2 m and 2.83 m are within 3 m
    assert coarse[9:12, 9:12].min() == 5.0 and coarse[10, 12] == 0.0
    with pytest.raises(NoeError, match="clearance_radius_m must be non-negative"):
        TrainConfig(clearance_radius_m=-1.0)


def test_clearance_radius_raises_what_the_terrain_terms_clear_and_not_the_altitude_label(small_terrain, flat_terrain):
    """With radius r, L_elevation and L_terrain measure height above the highest ground within r (the
    dilated grid, looked up like the ground); L_altitude still learns the ground under the waypoint."""
    plain, wide = LossTerrain.of(small_terrain), LossTerrain.of(small_terrain, clearance_radius_m=5.0)
    assert plain.floors is None
    world = torch.tensor([[[[30.0, 40.0, 20.0], [70.0, 70.0, 20.0], [62.5, 84.25, 20.0]]]])  # (1, 1, 3, 3)
    floor, ground = wide.floor(world), wide.ground(world)
    assert torch.equal(ground, plain.ground(world)) and torch.equal(plain.floor(world), ground)
    expected = []
    for x, y in world[0, 0, :, :2].tolist():  # bilinear between the dilated nodes around (x, y)
        x0, y0 = int(x), int(y)
        nodes = dilated(np.asarray(small_terrain.elevations), 1.0, 5.0)[y0:y0 + 2, x0:x0 + 2]
        fx, fy = x - x0, y - y0
        expected.append(nodes[0, 0] * (1 - fx) * (1 - fy) + nodes[0, 1] * fx * (1 - fy)
                        + nodes[1, 0] * (1 - fx) * fy + nodes[1, 1] * fx * fy)
    np.testing.assert_allclose(floor[0, 0].numpy(), expected, rtol=1e-5)
    assert (floor > ground + 0.1).all()  # on the hills' slopes the floor lies above the ground
    cfg, out, batch = TrainConfig(stop_gradient_xy=True), _output(), _batch()
    base = objective(out, batch, plain, "ours", cfg)
    raised = objective(out, batch, wide, "ours", replace(cfg, clearance_radius_m=5.0))
    assert torch.equal(raised["altitude"], base["altitude"]) and torch.equal(raised["collision"], base["collision"])
    assert raised["elevation"] != base["elevation"]
    (grad,) = torch.autograd.grad(raised["elevation"], [out.waypoints])
    assert grad[..., 2].abs().sum() > 0 and grad[..., :2].abs().sum() == 0  # still z only
    flat = objective(out, batch, LossTerrain.of(flat_terrain, clearance_radius_m=5.0), "ours", cfg)
    assert torch.equal(flat["elevation"], objective(out, batch, LossTerrain.of(flat_terrain), "ours", cfg)["elevation"])


PAPER = ExpertConfig()
"""The paper's vehicle: turn radius 3 m, climb and descent 0.6 rad (tan 0.684)."""


def _excess(points: list[list[float]], vehicle: ExpertConfig = PAPER) -> torch.Tensor:
    return limit_excess(torch.tensor(points, dtype=torch.float64), vehicle)


def test_flyability_is_zero_for_a_flyable_polyline():
    """Level, climbing and descending at 0.5 rad, and turning 40 degrees every 10 m (radius 14.6 m)."""
    heading = np.cumsum(np.radians([0, 40, -40, 40, 0]))
    xy = np.vstack([[0, 0], np.cumsum(10 * np.stack([np.cos(heading), np.sin(heading)], 1), 0)])
    z = np.array([0, 0, 10 * math.tan(0.5), 0, -10 * math.tan(0.5), -10 * math.tan(0.5)])
    points = np.column_stack([xy, z])
    assert _excess(points.tolist()).abs().max().item() == 0.0
    assert dynamic_infeasible_share(points, 3.0, 0.6) == 0.0
    waypoints = torch.tensor(points[1:], dtype=torch.float32)[None, None].requires_grad_()
    loss = l_flyability(waypoints, PAPER)  # the vehicle at the origin of its yaw frame
    loss.backward()
    assert loss.item() == 0.0 and waypoints.grad.abs().sum() == 0.0


def test_a_too_steep_segment_is_penalised_by_its_excess_height_and_pushed_flatter():
    """10 m up over 10 m: 10 - 10 tan(0.6) = 3.16 m over the climb limit; 8 m down over 10 m: 1.16 m
    over the descent limit. The gradient lowers the climb's end and raises the descent's."""
    points = torch.tensor([[0.0, 0, 0], [10, 0, 10], [20, 0, 2]], dtype=torch.float64, requires_grad=True)
    excess = limit_excess(points, PAPER)
    expected = [10 - 10 * math.tan(0.6 * (1 + 1e-6)), 8 - 10 * math.tan(0.6 * (1 + 1e-6))]
    assert excess.tolist() == pytest.approx(expected, abs=1e-5)
    (grad,) = torch.autograd.grad(excess[0], points, retain_graph=True)
    assert grad[1, 2] > 0 and grad[0, 2] < 0  # descending along the gradient flattens the climb
    assert grad[1, 0] < 0  # ... as does a longer segment
    (grad,) = torch.autograd.grad(excess[1], points)
    assert grad[2, 2] < 0 and grad[1, 2] > 0  # the descent flattens from both ends
    steeper = limit_excess(points.detach() * torch.tensor([1.0, 1.0, 1.5], dtype=torch.float64), PAPER)
    assert (steeper > excess).all()


def test_a_too_sharp_turn_is_penalised_by_its_radius_shortfall_and_pushed_wider():
    """A right angle after 4 m: the circle through (0, 0), (4, 0), (4, 4) has radius 2.83 m, 0.17 m
    short of 3 m; the first segment has no turn. Moving the last point on straightens the turn."""
    points = torch.tensor([[0.0, 0, 0], [4, 0, 0], [4, 4, 0]], dtype=torch.float64, requires_grad=True)
    excess = limit_excess(points, PAPER)
    assert excess.tolist() == pytest.approx([0.0, 3.0 * (1 - 1e-6) - 2 * math.sqrt(2)], abs=1e-6)
    (grad,) = torch.autograd.grad(excess[1], points)
    assert grad[2, 0] < 0 and grad[2, 1] < 0  # the last point further out on either axis: a wider circle
    for _ in range(50):  # plain gradient descent on the excess alone makes the turn flyable
        (grad,) = torch.autograd.grad(limit_excess(points, PAPER).sum(), points)
        with torch.no_grad():
            points -= 0.5 * grad
    assert limit_excess(points, PAPER).max().item() == 0.0
    assert dynamic_infeasible_share(points.detach().numpy(), 3.0, 0.6) == 0.0
    reversal = _excess([[0, 0, 0], [10, 0, 0], [5, 0, 0]])
    assert reversal[1].item() == pytest.approx(3.0)  # straight back: radius 0, as the evaluation counts it


@pytest.mark.parametrize("vehicle", [PAPER, ExpertConfig(turn_radius_m=66.67, max_climb_rad=0.2, max_descent_rad=0.35)],
                         ids=["paper", "fixed-wing"])
def test_flyability_penalises_exactly_the_segments_the_evaluation_counts(vehicle):
    """Random polylines (segments of a third of the turn radius to seven times it) turning and
    climbing around the limits: a segment has a positive excess where ``dynamic_infeasible_share``
    counts it, so the shares agree polyline for polyline, and a polyline has a positive penalty
    exactly when any of it is counted."""
    rng = np.random.default_rng(7)
    counted = penalised = 0
    for _ in range(300):
        n = int(rng.integers(2, 12))
        length = rng.uniform(1.0, 20.0, n) * vehicle.turn_radius_m / 3.0  # the same shapes at every scale
        heading = np.cumsum(rng.normal(0.0, 0.8, n))
        climb = rng.normal(0.0, 0.8 * vehicle.max_climb_rad, n)
        steps = np.stack([length * np.cos(heading), length * np.sin(heading), length * np.tan(climb)], 1)
        points = np.vstack([rng.normal(0, 50, (1, 3)), steps]).cumsum(0)
        excess = limit_excess(torch.tensor(points), vehicle).numpy()
        share = dynamic_infeasible_share(points, vehicle.turn_radius_m, vehicle.max_climb_rad,
                                         vehicle.descent_limit_rad)
        assert (excess > 0).mean() == share
        counted += share > 0
        penalised += excess.sum() > 0
    assert counted == penalised and 50 < counted < 290  # both kinds of polyline are drawn


def test_flyability_of_the_yaw_frame_is_that_of_the_world_path():
    """The policy's frame (vehicle at the origin, rotated by its yaw) gives the world path's values:
    the planned path is the vehicle's position followed by the waypoints."""
    out, batch = _output(), _batch()
    world = yaw_frame_to_world(out.waypoints.detach(), batch["position"], batch["yaw"]).double()
    starts = batch["position"].double()[:, None, None].expand(-1, world.shape[1], 1, 3)
    in_world = limit_excess(torch.cat([starts, world], dim=2), PAPER).mean()
    assert l_flyability(out.waypoints, PAPER).item() == pytest.approx(in_world.item(), rel=1e-5)
    assert in_world > 0  # the test paths descend and turn beyond the limits in places


def test_flyability_is_ours_only_and_off_by_default(small_terrain):
    """k = 0 by default: the total is the six terms' sum and the gradient theirs; with k > 0 the
    term adds its weighted value; BC never has it. A negative weight is refused."""
    terrain, out, batch = LossTerrain.of(small_terrain), _output(), _batch()
    assert TrainConfig().loss_weights.flyability == 0.0
    off = objective(out, batch, terrain, "ours", TrainConfig())
    on = objective(out, batch, terrain, "ours", TrainConfig(loss_weights=LossWeights(flyability=10.0)))
    assert off["flyability"].item() > 0 and torch.equal(off["flyability"], on["flyability"])
    assert on["total"].item() == pytest.approx(off["total"].item() + 10.0 * off["flyability"].item(), rel=1e-6)
    six = sum(getattr(TrainConfig().loss_weights, name) * off[name] for name in LOSS_TERMS if name != "flyability")
    assert torch.equal(torch.autograd.grad(off["total"], out.waypoints, retain_graph=True)[0],
                       torch.autograd.grad(six, out.waypoints)[0])
    assert "flyability" not in objective(out, batch, terrain, "bc", TrainConfig(loss_weights=LossWeights(flyability=10.0)))
    strict = LossTerrain.of(small_terrain, vehicle=ExpertConfig(turn_radius_m=30.0))
    assert objective(out, batch, strict, "ours", TrainConfig())["flyability"] > off["flyability"]
    with pytest.raises(NoeError, match="LossWeights.flyability must be a non-negative number"):
        LossWeights(flyability=-1.0)
