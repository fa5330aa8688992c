"""The student network: every head's shape at both presets, its frames, and the lite size budget."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from models.config import preset
from models.policy.network import (
    PolicyOutput,
    StudentPolicy,
    build_policy,
    parameter_count,
    ray_elevation_sines,
)
from terrains.camera import CameraConfig
from terrains.errors import NoeError


@pytest.mark.parametrize(("name", "size"), [("lite", 64), ("lite", 32), ("paper", 32)])
def test_every_head_has_its_shape(name, size):
    config = preset(name, camera=CameraConfig(width=size, height=size))
    model = build_policy(config).eval()
    B, M, N = 2, config.policy.n_modes, config.data.n_waypoints
    with torch.no_grad():
        out = model(torch.rand(B, 3, size, size), torch.rand(B, 3, size, size), torch.zeros(B, 2), torch.rand(B, 3))
    assert isinstance(out, PolicyOutput)
    assert out.log_depth.shape == (B, 1, size, size)
    assert out.waypoints.shape == (B, M, N, 3)
    assert out.cost.shape == (B, M)
    assert out.elevation.shape == (B, M, N)
    assert all(torch.isfinite(t).all() for t in out)


def test_paper_preset_uses_resnet50_encoders():
    config = preset("paper", camera=CameraConfig(width=32, height=32))
    model = build_policy(config)
    assert model.depth.encoder.channels == (256, 512, 1024, 2048)
    assert model.planner_encoder.stem[0].in_channels == 7  # two RGB images and the log depth
    assert len(model.planner_encoder.stages[2]) == 6  # ResNet50's 3-4-6-3 bottleneck layout


def test_lite_policy_fits_the_size_budget():
    model = build_policy(preset("lite"))
    # weights plus Adam's two moments, in float32, must stay under the 20 MB checkpoint budget
    assert 3 * 4 * parameter_count(model) < 20e6


def test_waypoints_are_offsets_from_a_straight_level_prior():
    config = preset("lite", camera=CameraConfig(width=32, height=32))
    model = build_policy(config).eval()
    with torch.no_grad():  # zero the last layer: the raw offsets vanish and the prior remains
        model.head[-1].weight.zero_()
        model.head[-1].bias.zero_()
        out = model(torch.rand(1, 3, 32, 32), torch.rand(1, 3, 32, 32), torch.zeros(1, 2), torch.zeros(1, 3))
    d = config.data.spacing_m
    expected = torch.tensor([[k * d, 0.0, 0.0] for k in range(1, config.data.n_waypoints + 1)])
    assert torch.allclose(out.waypoints[0, 0], expected)
    assert out.elevation.abs().max() == 0 and out.cost.abs().max() == 0


def test_gradients_reach_both_branches_from_the_waypoints():
    config = preset("lite", camera=CameraConfig(width=32, height=32))
    model = build_policy(config)
    out = model(torch.rand(2, 3, 32, 32), torch.rand(2, 3, 32, 32), torch.zeros(2, 2), torch.rand(2, 3))
    out.waypoints.sum().backward()
    # the planning branch reads the estimated depth, so the path loss also trains the depth encoder
    assert model.depth.encoder.stem[0].weight.grad.abs().sum() > 0
    assert model.planner_encoder.stem[0].weight.grad.abs().sum() > 0
    assert model.pose_mlp[0].weight.grad.abs().sum() > 0


def test_image_size_must_be_a_multiple_of_32():
    config = preset("lite")
    with pytest.raises(NoeError, match="multiple of 32"):
        StudentPolicy(config.policy, CameraConfig(width=48, height=64), 10)


def test_bad_widths_are_refused():
    with pytest.raises(NoeError, match="widths"):
        replace(preset("lite").policy, widths=(16, 32, 64))


def test_depth_widths_widen_the_depth_branch_only_and_survive_the_config_round_trip():
    lite = preset("lite", camera=CameraConfig(width=32, height=32))
    wide = replace(lite, policy=replace(lite.policy, depth_widths=(32, 64, 128, 256)))
    narrow_model, wide_model = build_policy(lite), build_policy(wide)
    assert narrow_model.depth.encoder.channels == (16, 32, 64, 128)
    assert wide_model.depth.encoder.channels == (32, 64, 128, 256)
    assert wide_model.planner_encoder.channels == narrow_model.planner_encoder.channels
    assert parameter_count(wide_model.planner_encoder) == parameter_count(narrow_model.planner_encoder)
    assert parameter_count(wide_model.depth) > 3 * parameter_count(narrow_model.depth)
    assert 4 * parameter_count(wide_model) < 20e6  # a shipped checkpoint (weights only) stays inside the budget
    with torch.no_grad():
        out = wide_model.eval()(torch.rand(1, 3, 32, 32), torch.rand(1, 3, 32, 32), torch.zeros(1, 2), torch.rand(1, 3))
    assert out.log_depth.shape == (1, 1, 32, 32)
    assert type(wide).from_dict(wide.to_dict()) == wide  # a checkpoint's JSON keeps the tuple
    assert type(lite).from_dict(lite.to_dict()).policy.depth_widths is None
    with pytest.raises(NoeError, match="depth widths"):
        replace(lite.policy, depth_widths=(32, 64, 128))


def test_a_pool_grid_keeps_where_features_lie_and_both_options_export_to_onnx(tmp_path):
    from models.policy.checkpoint import save_untrained_checkpoint
    from models.policy.onnx_export import OnnxPolicy, export_onnx

    lite = preset("lite")  # 64 x 64: the planning branch's last map is 2 x 2
    grid = replace(lite, policy=replace(lite.policy, planner_pool_grid=2))
    pooled, gridded = build_policy(lite), build_policy(grid)
    channels = gridded.planner_encoder.channels[-1]
    assert gridded.head[0].in_features == 4 * channels + grid.policy.mlp_hidden
    assert pooled.head[0].in_features == channels + lite.policy.mlp_hidden
    features = torch.arange(2 * channels * 4, dtype=torch.float32).view(2, channels, 2, 2)
    mirrored = features.flip(-1)  # the same features, left and right swapped
    assert torch.equal(pooled.planner_pool(features).flatten(1), pooled.planner_pool(mirrored).flatten(1))
    assert torch.equal(gridded.planner_pool(features).flatten(1), features.flatten(1))  # the grid is the map itself
    assert not torch.equal(gridded.planner_pool(mirrored).flatten(1), features.flatten(1))
    assert type(grid).from_dict(grid.to_dict()) == grid
    old = lite.to_dict()
    del old["policy"]["planner_pool_grid"]  # a checkpoint written before the field: the paper's global pool
    assert type(lite).from_dict(old).policy.planner_pool_grid == 1
    with pytest.raises(NoeError, match="planner_pool_grid 3 must divide"):
        build_policy(replace(lite, policy=replace(lite.policy, planner_pool_grid=3)))
    with pytest.raises(NoeError, match="planner_pool_grid"):
        replace(lite.policy, planner_pool_grid=0)

    both = replace(grid, policy=replace(grid.policy, depth_ray_elevation=True))  # exports with the ray channel too
    torch.manual_seed(0)
    checkpoint = save_untrained_checkpoint(tmp_path / "grid.pt", both, "ours", "t", "test")
    runner = OnnxPolicy(export_onnx(checkpoint, tmp_path / "grid.onnx"))
    model = build_policy(runner.config).eval()
    model.load_state_dict(torch.load(checkpoint, weights_only=True)["model"])
    inputs = [np.random.default_rng(1).random(s, dtype=np.float32) for s in ((2, 3, 64, 64), (2, 3, 64, 64), (2, 2), (2, 3))]
    with torch.no_grad():
        expected = model(*(torch.from_numpy(a) for a in inputs))
    for got, want in zip(runner(*inputs), expected, strict=True):
        assert np.allclose(got, want.numpy(), atol=1e-4, rtol=1e-4)


def test_the_depth_branch_may_read_its_rays_elevation_under_the_attitude():
    from terrains.camera import camera_rays, quaternion_from_euler, rotation_matrix

    lite = preset("lite", camera=CameraConfig(width=32, height=32))
    rays = torch.from_numpy(camera_rays(lite.camera)).float()
    attitude = torch.tensor([[0.3, -0.2], [-0.5, 0.4]])
    sines = ray_elevation_sines(rays, attitude)
    for b, (roll, pitch) in enumerate(attitude.tolist()):
        body = rotation_matrix(quaternion_from_euler(roll, pitch, 1.1))  # yaw leaves the elevation alone
        assert np.allclose(sines[b].numpy(), (rays.numpy() @ body.T)[..., 2], atol=1e-6)

    sighted = replace(lite, policy=replace(lite.policy, depth_ray_elevation=True))
    plain, seeing = build_policy(lite).eval(), build_policy(sighted).eval()
    assert seeing.depth.encoder.stem[0].in_channels == 4 and plain.depth.encoder.stem[0].in_channels == 3
    images = torch.rand(2, 3, 32, 32)
    level, banked = torch.zeros(2, 2), attitude
    with torch.no_grad():
        assert torch.equal(plain.depth(images, images, level), plain.depth(images, images, banked))
        assert not torch.allclose(seeing.depth(images, images, level), seeing.depth(images, images, banked))
    assert type(sighted).from_dict(sighted.to_dict()) == sighted
