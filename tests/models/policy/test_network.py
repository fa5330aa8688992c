"""The student network: every head's shape at both presets, its frames, and the lite size budget."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from models.config import preset
from models.policy.network import (
    PolicyOutput,
    StudentPolicy,
    build_policy,
    parameter_count,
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
