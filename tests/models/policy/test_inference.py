"""Inference: the plan call in world coordinates, the paper's protocol, and ONNX parity."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from models.policy.inference import PolicyPlanner
from models.policy.network import build_policy
from models.policy.onnx_runtime import OnnxPolicy
from terrains import CameraImages, TerrainRenderer
from terrains.camera import quaternion_from_euler, world_to_yaw_frame, yaw_frame_to_world
from terrains.errors import NoeError


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory, write_tiny_checkpoint):
    """An untrained but complete checkpoint: weights are random, the frames are what is tested."""
    return write_tiny_checkpoint(tmp_path_factory.mktemp("ckpt") / "ours.pt")


def _images(seed: int = 0) -> CameraImages:
    rng = np.random.default_rng(seed)
    return CameraImages(rng.integers(0, 256, (32, 32, 3), dtype=np.uint8),
                        rng.integers(0, 256, (32, 32, 3), dtype=np.uint8), np.full((32, 32), 50.0, np.float32))


@pytest.mark.parametrize("backend", ["onnx", "torch"])
def test_plan_is_the_network_in_world_coordinates(checkpoint, backend):
    planner = PolicyPlanner.load(checkpoint, backend=backend)
    assert planner.backend == backend
    position, roll, pitch, yaw = np.array([40.0, 50.0, 30.0]), 0.05, -0.1, 0.7
    heading_world = np.array([60.0, 20.0, -5.0])
    plan = planner.plan(_images(), position, quaternion_from_euler(roll, pitch, yaw), heading_world)

    model = build_policy(planner.config).eval()
    model.load_state_dict(torch.load(checkpoint, weights_only=True)["model"])
    images = _images()
    heading = world_to_yaw_frame(heading_world, np.zeros(3), yaw) / 100.0
    with torch.no_grad():
        out = model(*(torch.tensor(a, dtype=torch.float32)[None] for a in (
            images.rgb_forward.transpose(2, 0, 1) / 255, images.rgb_tilted.transpose(2, 0, 1) / 255,
            [roll, pitch], heading)))
    expected = yaw_frame_to_world(out.waypoints[0].numpy().astype(np.float64), position, yaw)
    assert plan.modes.shape == (3, 10, 3) and np.allclose(plan.modes, expected, atol=1e-4)
    assert plan.chosen == int(np.argmin(plan.costs)) and np.array_equal(plan.waypoints, plan.modes[plan.chosen])
    assert np.allclose(plan.elevations, out.elevation[0].numpy() + position[2], atol=1e-4)
    assert plan.log_depth.shape == (32, 32) and np.allclose(plan.depth_m, np.exp(10 * plan.log_depth))
    assert np.allclose(plan.log_depth, out.log_depth[0, 0].numpy(), atol=1e-4)
    assert plan.inference_ms > 0


def test_plan_refuses_images_of_another_size(checkpoint):
    planner = PolicyPlanner.load(checkpoint)
    small = CameraImages(np.zeros((16, 16, 3), np.uint8), np.zeros((16, 16, 3), np.uint8), np.ones((16, 16)))
    with pytest.raises(NoeError, match="does not match"):
        planner.plan(small, np.zeros(3), quaternion_from_euler(0, 0, 0), np.ones(3))


def test_plan_to_goal_follows_the_papers_protocol(checkpoint, small_terrain):
    planner = PolicyPlanner.load(checkpoint)
    start, goal = np.array([30.0, 30.0, 40.0]), np.array([80.0, 90.0, 35.0])
    with TerrainRenderer(small_terrain, planner.config.camera) as renderer:
        path, plan, images = planner.plan_to_goal(renderer, start, goal)
        again = planner.plan(renderer.render(start, quaternion_from_euler(0, 0, np.arctan2(60, 50))),
                             start, quaternion_from_euler(0, 0, np.arctan2(60, 50)), goal - start)
    assert path.planner == "ours" and path.feasible
    assert np.array_equal(path.positions[0], start) and np.allclose(path.positions[1:], plan.waypoints)
    assert path.quaternions_wxyz.shape == (11, 4)
    assert np.allclose(path.quaternions_wxyz[0], quaternion_from_euler(0, 0, np.arctan2(60, 50)))
    assert np.allclose(plan.modes, again.modes, atol=1e-5)  # camera faces the goal, level; heading goal - start
    assert images.rgb_forward.shape == (32, 32, 3)
    assert path.extras["chosen_mode"] == plan.chosen and path.planning_time_s == pytest.approx(plan.inference_ms / 1e3)
    assert set(path.to_json(small_terrain)) >= {"waypoints", "length_m", "mean_z_m", "min_clearance_m"}


def test_onnx_export_gives_the_same_outputs(checkpoint, tmp_path, capsys, tiny_policy_config):
    import noe

    onnx_path = tmp_path / "ours.onnx"
    assert noe.main(["export-onnx", "--checkpoint", str(checkpoint), "--out", str(onnx_path)]) == 0
    assert noe.main(["export-onnx", "--checkpoint", str(tmp_path / "none.pt"), "--out", str(onnx_path)]) == 2
    assert "does not exist" in capsys.readouterr().err
    runner = OnnxPolicy(onnx_path)
    assert runner.config == tiny_policy_config and runner.method == "ours"
    model = build_policy(runner.config).eval()
    model.load_state_dict(torch.load(checkpoint, weights_only=True)["model"])
    inputs = [np.random.default_rng(1).random(s, dtype=np.float32) for s in ((2, 3, 32, 32), (2, 3, 32, 32), (2, 2), (2, 3))]
    with torch.no_grad():
        expected = model(*(torch.from_numpy(a) for a in inputs))
    for got, want in zip(runner(*inputs), expected, strict=True):  # a batch of 2 through the dynamic batch axis
        assert np.allclose(got, want.numpy(), atol=1e-4, rtol=1e-4)

    position, quaternion = np.array([40.0, 50.0, 30.0]), quaternion_from_euler(0.0, 0.0, -1.2)
    via_onnx = PolicyPlanner.load(onnx_path).plan(_images(), position, quaternion, np.array([50.0, 0, 0]))
    via_torch = PolicyPlanner.load(checkpoint, backend="torch").plan(_images(), position, quaternion, np.array([50.0, 0, 0]))
    assert np.allclose(via_onnx.modes, via_torch.modes, atol=1e-3) and via_onnx.chosen == via_torch.chosen


def test_onnx_files_that_are_not_noe_policies_are_refused(tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"\x08\x07garbage")
    with pytest.raises(NoeError, match="cannot be loaded"):
        OnnxPolicy(bad)
    plain = tmp_path / "plain.onnx"
    torch.onnx.export(torch.nn.Linear(2, 2), (torch.zeros(1, 2),), str(plain), dynamo=False)
    with pytest.raises(NoeError, match="not exported by noe"):
        PolicyPlanner.load(plain)


def test_a_policy_loads_after_a_renderer_exists(checkpoint, tmp_path):
    """torchvision imports triton, which segfaulted when a MuJoCo EGL context already existed:
    a fresh process (this one has torchvision loaded already) renders first, then loads and plans."""
    import os
    import subprocess
    import sys

    script = tmp_path / "order.py"
    script.write_text(
        "import sys\n"
        "import numpy as np\n"
        "from terrains import ElevationMap, TerrainRenderer\n"
        "from terrains.camera import CameraConfig\n"
        "emap = ElevationMap(np.zeros((60, 60), np.float32), 1.0)\n"
        "with TerrainRenderer(emap, CameraConfig(width=32, height=32)) as renderer:\n"
        "    from models.policy.inference import PolicyPlanner\n"
        "    planner = PolicyPlanner.load(sys.argv[1], backend='torch')\n"
        "    path, plan, _ = planner.plan_to_goal(renderer, np.array([10.0, 10, 8]), np.array([50.0, 40, 8]))\n"
        "print(len(path.positions))\n")
    result = subprocess.run([sys.executable, str(script), str(checkpoint)], capture_output=True, text=True,
                            timeout=300, env={**os.environ, "MUJOCO_GL": "egl"}, cwd=os.getcwd())
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.split()[-1] == "11"
