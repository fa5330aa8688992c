"""Planning with a trained policy: camera images and a pose in, a world-frame path out.

    planner = PolicyPlanner.load("models/checkpoints/ours.pt")     # onnxruntime, via ours.onnx beside it
    planner = PolicyPlanner.load("models/checkpoints/ours.pt", backend="torch")  # the checkpoint on torch
    path, plan, images = planner.plan_to_goal(renderer, start_xyz, goal_xyz)

:meth:`PolicyPlanner.plan` is one call from (two images, pose, heading) to the chosen path in
world coordinates plus all modes, their predicted costs, the predicted elevations and depth.
The mode flown is the one with the lowest predicted collision cost (paper Section 4.6).

:meth:`PolicyPlanner.plan_to_goal` follows the paper's evaluation protocol: the camera at the
start is yawed to face the goal with roll = pitch = 0, the heading input is ``goal - start``
(in training it is the expert path's position ~112 m ahead, so goals within 100 m match it), and
the path is the start followed by the chosen waypoints. ``planning_time_s`` is the network's
time (pre- and post-processing included), not the rendering, which stands in for the sensor.
The network cannot know whether its path is collision-free: ``feasible`` is always true and
clearance is judged by ``models.path.path_metrics`` against the map.

Backends: a ``.onnx`` file always runs on onnxruntime; a checkpoint runs on onnxruntime by default
(its export is found or made by :mod:`models.policy.onnx_cache`, so planning needs no torch) or on
torch with ``backend="torch"``. Their outputs agree within 1e-4 (tested); on the CPU the network
runs 3-8 times faster on onnxruntime (``docs/server.md``). Images, heading and depth are scaled by
:mod:`models.policy.processing`, as in the dataset.
"""

from __future__ import annotations

import math
import time
import typing
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from terrains.camera import (
    euler_from_quaternion,
    quaternion_from_euler,
    world_to_yaw_frame,
    yaw_frame_to_world,
)
from terrains.errors import NoeError, alternatives
from terrains.polyline import climb_angles

from ..config import NoeConfig
from ..path import PlannedPath
from .output import PolicyOutput
from .processing import depth_from_log, heading_input, rgb_input

PolicyBackend = Literal["onnx", "torch"]
"""What runs a checkpoint: onnxruntime (the default, no torch) or torch."""
BACKENDS: tuple[PolicyBackend, ...] = typing.get_args(PolicyBackend)

Network = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], PolicyOutput]
"""The policy as a function of float32 arrays (torch or onnxruntime behind it)."""


@dataclass(frozen=True)
class PolicyPlan:
    """One forward pass of the policy, in world coordinates."""

    waypoints: np.ndarray
    """(N_T, 3) world positions of the chosen mode."""
    modes: np.ndarray
    """(M, N_T, 3) world positions of every mode."""
    costs: np.ndarray
    """(M,) predicted collision cost of each mode."""
    chosen: int
    """Index of the chosen mode (the lowest predicted cost)."""
    elevations: np.ndarray
    """(M, N_T) predicted absolute terrain elevation under each waypoint, metres."""
    log_depth: np.ndarray
    """(H, W) predicted forward log depth, scaled like the dataset (``log(depth_m) / log_depth_scale``)."""
    inference_ms: float
    """Wall time of the plan call, milliseconds."""
    log_depth_scale: float
    """The policy's ``DataConfig.log_depth_scale``, to turn ``log_depth`` back into metres."""

    @property
    def depth_m(self) -> np.ndarray:
        """(H, W) predicted forward depth in metres."""
        return depth_from_log(self.log_depth, self.log_depth_scale)


class PolicyPlanner:
    """A trained policy ready to plan on the CPU; build it with :meth:`load`."""

    def __init__(self, network: Network, config: NoeConfig, method: str, source: str, backend: PolicyBackend,
                 loaded_from: Path) -> None:
        self.network = network
        self.config = config
        self.method = method
        """``"ours"`` or ``"bc"``: the planner's name in paths and tables."""
        self.source = source
        """The file that runs: the ``.onnx`` for onnxruntime, the checkpoint for torch."""
        self.backend = backend
        """``"onnx"`` (onnxruntime) or ``"torch"``: what runs the network."""
        self.loaded_from = loaded_from
        """The path :meth:`load` was given: its folder is the pair's, and holds the pair's own onboard
        calibration if it has one (``models.flight.calibration_beside``)."""

    @classmethod
    def load(cls, path: str | Path, *, backend: PolicyBackend = "onnx", threads: int | None = 1) -> PolicyPlanner:
        """From an exported ``.onnx`` (onnxruntime) or a checkpoint, run by ``backend`` (module docstring).

        ``threads`` caps the intra-op threads (``None``: the library's default). One plan is a
        batch of one small image pair, too little work to gain from threads, and on a busy
        machine OpenMP threads contend badly: at a load of 8 on 2 cores the lite policy took
        413 +- 558 ms a plan with torch's 2 threads and 12 +- 5 ms with one. For torch the cap
        is process-wide (``torch.set_num_threads``).
        """
        path = Path(path)
        if backend not in BACKENDS:
            raise NoeError(f"policy backend must be {alternatives(BACKENDS)}, got {backend!r}")
        if path.suffix == ".onnx" or backend == "onnx":
            from .onnx_cache import onnx_for_checkpoint
            from .onnx_runtime import OnnxPolicy

            if path.suffix == ".onnx":
                runner = OnnxPolicy(path, threads=threads)
            else:
                runner = onnx_for_checkpoint(path, threads=threads)
            return cls(runner, runner.config, runner.method, str(runner.path), "onnx", path)
        try:
            import torch
        except ImportError:
            raise NoeError("the torch backend needs torch: pip install 'noe[train]', or use the onnx backend") from None

        from .checkpoint import load_checkpoint

        if threads is not None:
            torch.set_num_threads(threads)
        ckpt = load_checkpoint(path)
        return cls(_torch_network(ckpt), ckpt["config"], ckpt["method"], str(path), "torch", path)

    def plan(self, images: Any, position: np.ndarray, quaternion_wxyz: np.ndarray,
             heading_world: np.ndarray) -> PolicyPlan:
        """Plan from ``images`` (a ``terrains.rendering.CameraImages``) at a pose; ``heading_world``
        is the desired direction of travel in metres (not yet divided by the heading scale)."""
        start = time.perf_counter()
        position = np.asarray(position, dtype=np.float64).reshape(3)
        roll, pitch, yaw = euler_from_quaternion(quaternion_wxyz)
        heading = world_to_yaw_frame(np.asarray(heading_world, dtype=np.float64), np.zeros(3), yaw)
        heading = heading_input(heading, self.config.data.heading_scale)
        out = self.network(self._image(images.rgb_forward), self._image(images.rgb_tilted),
                           np.array([[roll, pitch]], dtype=np.float32), heading[None].astype(np.float32))
        modes = yaw_frame_to_world(out.waypoints[0].astype(np.float64), position, yaw)  # (M, N_T, 3)
        costs = out.cost[0].astype(np.float64)
        chosen = int(np.argmin(costs))
        return PolicyPlan(
            waypoints=modes[chosen], modes=modes, costs=costs, chosen=chosen,
            elevations=out.elevation[0].astype(np.float64) + position[2],
            log_depth=out.log_depth[0, 0], inference_ms=(time.perf_counter() - start) * 1e3,
            log_depth_scale=self.config.data.log_depth_scale,
        )

    def plan_to_goal(self, renderer: Any, start_xyz: np.ndarray, goal_xyz: np.ndarray
                     ) -> tuple[PlannedPath, PolicyPlan, Any]:
        """The paper's protocol (module docstring): render at the start facing the goal, plan once."""
        start = np.asarray(start_xyz, dtype=np.float64).reshape(3)
        goal = np.asarray(goal_xyz, dtype=np.float64).reshape(3)
        yaw = math.atan2(goal[1] - start[1], goal[0] - start[0])
        quaternion = quaternion_from_euler(0.0, 0.0, yaw)
        images = renderer.render(start, quaternion)
        plan = self.plan(images, start, quaternion, goal - start)
        positions = np.vstack([start, plan.waypoints])
        path = PlannedPath(
            planner=self.method, feasible=True, positions=positions,
            quaternions_wxyz=path_quaternions(positions, quaternion),
            planning_time_s=plan.inference_ms / 1e3,
            extras={"chosen_mode": plan.chosen, "predicted_costs": plan.costs.tolist(),
                    "inference_ms": plan.inference_ms},
        )
        return path, plan, images

    def _image(self, rgb: np.ndarray) -> np.ndarray:
        """uint8 (H, W, 3) to float32 (1, 3, H, W) in [0, 1], checked against the camera size."""
        cam = self.config.camera
        if rgb.shape != (cam.height, cam.width, 3):
            raise NoeError(f"image of shape {rgb.shape} does not match the policy's camera "
                           f"{cam.height}x{cam.width}x3")
        return rgb_input(rgb)[None]


def path_quaternions(positions: np.ndarray, start_wxyz: np.ndarray) -> np.ndarray:
    """(T, 4) orientations along a polyline: the start keeps its pose, every later point faces
    along the segment that reaches it (yaw and flight-path pitch, no roll)."""
    d = np.diff(positions, axis=0)
    yaw = np.arctan2(d[:, 1], d[:, 0])
    pitch = climb_angles(positions)
    rest = [quaternion_from_euler(0.0, float(p), float(y)) for p, y in zip(pitch, yaw, strict=True)]
    return np.vstack([np.asarray(start_wxyz, dtype=np.float64)[None], *rest])


def _torch_network(ckpt: dict[str, Any]) -> Network:
    """A checkpoint's policy as a function of arrays, in eval mode, without autograd."""
    import torch

    from .network import build_policy

    model = build_policy(ckpt["config"])
    model.load_state_dict(ckpt["model"])
    model.eval()

    def run(rgb_forward: np.ndarray, rgb_tilted: np.ndarray, attitude: np.ndarray,
            heading: np.ndarray) -> PolicyOutput:
        with torch.inference_mode():
            out = model(*(torch.from_numpy(a) for a in (rgb_forward, rgb_tilted, attitude, heading)))
        return PolicyOutput(*(t.numpy() for t in out))

    return run
