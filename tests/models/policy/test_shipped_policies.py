"""The shipped ``.onnx`` files are the exports of the shipped checkpoints and plan as they do.

A torch-free server runs ``models/checkpoints/{bc,ours}.onnx`` (and those of each vehicle's folder,
``models/checkpoints/<vehicle>/``); torch runs the ``.pt`` files. After retraining a shipped checkpoint,
``noe export-onnx`` (no arguments) writes every export again; until then the first test fails.

Tolerance: every output within 1e-4 absolute + 1e-5 relative (metres for waypoints and
elevations; the network's units for log depth and cost). Measured on the 20 evaluation pairs:
at most 3.8e-5 m on waypoints, 1.7e-5 m on elevations, 4e-7 on log depth, 7e-7 on cost.
"""

from __future__ import annotations

import numpy as np
import pytest

from models.evaluation.runs import sample_pairs
from models.policy.inference import PolicyPlanner
from models.policy.onnx_cache import SHIPPED_CHECKPOINTS
from models.policy.onnx_runtime import OnnxPolicy, checkpoint_sha256
from terrains import TerrainRenderer, default_terrain
from terrains.camera import quaternion_from_euler

SHIPPED = sorted(str(p.relative_to(SHIPPED_CHECKPOINTS).with_suffix("")) for p in SHIPPED_CHECKPOINTS.glob("**/*.pt"))
"""Every shipped checkpoint, as ``bc``, ``ours``, ``fixed-wing/bc``, ...: the paper pair and each vehicle's."""
ATOL, RTOL = 1e-4, 1e-5


def test_the_paper_pair_and_the_fixed_wing_pair_are_shipped():
    assert SHIPPED == ["bc", "fixed-wing/bc", "fixed-wing/ours", "ours"]


@pytest.mark.parametrize("name", SHIPPED)
def test_the_shipped_onnx_is_the_export_of_the_shipped_checkpoint(name: str):
    export = OnnxPolicy(SHIPPED_CHECKPOINTS / f"{name}.onnx")
    assert export.checkpoint_sha256 == checkpoint_sha256(SHIPPED_CHECKPOINTS / f"{name}.pt"), (
        f"models/checkpoints/{name}.onnx is not the export of {name}.pt: run `noe export-onnx`")
    assert export.method == name.rsplit("/", 1)[-1]


@pytest.mark.parametrize("name", ["fixed-wing/bc", "fixed-wing/ours"])
def test_the_fixed_wing_pair_was_trained_in_the_fixed_wings_world_scaled_down(name: str):
    """What the server and ``noe evaluate`` read to fly it for ``fixed-wing`` at k = 66.67 / 3."""
    from models.vehicle import load_vehicle, training_world, world_scale

    config = PolicyPlanner.load(SHIPPED_CHECKPOINTS / f"{name}.onnx").config
    assert training_world(config).name == "fixed-wing/22.22"
    assert world_scale(training_world(config), load_vehicle("fixed-wing")) == pytest.approx(66.67 / 3)


@pytest.fixture(scope="module")
def evaluation_images():
    """Renders at the starts of 6 evaluation pairs on the default terrain, facing their goals."""
    emap = default_terrain()
    policy = PolicyPlanner.load(SHIPPED_CHECKPOINTS / "ours.onnx")
    pairs = sample_pairs(emap, 6, seed=0, expert=policy.config.expert)
    with TerrainRenderer(emap, policy.config.camera) as renderer:
        views = []
        for pair in pairs:
            quaternion = quaternion_from_euler(0.0, 0.0, float(np.arctan2(*(pair.goal - pair.start)[1::-1])))
            views.append((renderer.render(pair.start, quaternion), pair.start, quaternion, pair.goal - pair.start))
    return views


@pytest.mark.parametrize("name", SHIPPED)
def test_the_shipped_onnx_plans_as_the_shipped_checkpoint(name: str, evaluation_images):
    on_onnx = PolicyPlanner.load(SHIPPED_CHECKPOINTS / f"{name}.pt")
    on_torch = PolicyPlanner.load(SHIPPED_CHECKPOINTS / f"{name}.pt", backend="torch")
    assert (on_onnx.backend, on_onnx.source) == ("onnx", str(SHIPPED_CHECKPOINTS / f"{name}.onnx"))
    for images, position, quaternion, heading in evaluation_images:
        a = on_onnx.plan(images, position, quaternion, heading)
        b = on_torch.plan(images, position, quaternion, heading)
        assert a.chosen == b.chosen
        for field in ("modes", "costs", "elevations", "log_depth"):
            np.testing.assert_allclose(getattr(a, field), getattr(b, field), atol=ATOL, rtol=RTOL, err_msg=field)
    batch = [np.random.default_rng(4).random(s, dtype=np.float32) for s in ((3, 3, 64, 64), (3, 3, 64, 64), (3, 2), (3, 3))]
    for got, want in zip(on_onnx.network(*batch), on_torch.network(*batch), strict=True):
        np.testing.assert_allclose(got, want, atol=ATOL, rtol=RTOL)
