"""Camera rendering of a terrain with MuJoCo: the onboard forward RGB, tilted RGB and forward depth.

The paper renders its images in Isaac Sim (Section 3.1); we build a MuJoCo scene in memory from
the elevation map (:mod:`terrains.render_scene`) and render offscreen (``MUJOCO_GL=egl``). One
:class:`TerrainRenderer` holds one model and one GL context and is reused for every pose, because
building the scene and uploading the heightfields costs far more than a frame.

Choices (also in docs/method.md):

- The terrain is the elevation map itself as heightfield tiles, at full resolution near the
  camera and coarser only where a cell would look smaller than ``LOD_PIXELS`` pixel, so rendered
  depth agrees with the map the expert and the losses use. No trees or clutter geometry: they
  would be obstacles the elevation map does not know about, so labels and images would disagree.
  The texture carries the cues instead (see :mod:`terrains.render_scene`), with a directional
  sun, a gradient sky and distance fog for aerial perspective.
- Depth is the forward camera's planar distance along its optical axis in metres (what a depth
  camera reports), sky and anything beyond ``CameraConfig.max_depth_m`` clipped to that value.
  RGB and depth come from the same single-sample pass (``offsamples = 0``), so they agree exactly.
- Shadows are off: they cost three times the frame time on the software rasteriser.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .camera import CameraConfig, rotation_matrix, tilt_rotation
from .elevation_map import ElevationMap
from .errors import NoeError
from .render_scene import HIDDEN_GROUP, TIERS, TerrainTile, build_scene

os.environ.setdefault("MUJOCO_GL", "egl")  # headless offscreen by default; read when mujoco is imported

LOD_PIXELS = 1.0
"""A level of detail is used where its cells look at most this many pixels wide."""

BODY_TO_MUJOCO_CAMERA = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
"""Columns: the MuJoCo camera's x (right), y (up), z (backward) axes in our body frame
(x forward, y left, z up). A MuJoCo camera looks along its -z with +y up."""


@dataclass(frozen=True)
class CameraImages:
    """The three images of one pose (paper Fig. 5)."""

    rgb_forward: np.ndarray
    """(H, W, 3) uint8 forward camera."""
    rgb_tilted: np.ndarray
    """(H, W, 3) uint8 camera pitched down by ``CameraConfig.tilt_deg``."""
    depth_m: np.ndarray
    """(H, W) float32 forward planar depth in metres, clipped to ``CameraConfig.max_depth_m``."""


def camera_rotations(quaternion_wxyz: np.ndarray, tilt_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """World rotation matrices of the forward and tilted cameras in MuJoCo's camera convention."""
    body = rotation_matrix(quaternion_wxyz)
    return body @ BODY_TO_MUJOCO_CAMERA, body @ tilt_rotation(tilt_deg) @ BODY_TO_MUJOCO_CAMERA


@dataclass(frozen=True)
class _Tier:
    """One tier's tiles as arrays, for the vectorised choice of levels per pass."""

    boxes: np.ndarray
    """(n, 2, 3) lower and upper corners."""
    corners: np.ndarray
    """(n, 8, 3) the boxes' corners."""
    cell_m: np.ndarray
    """(n, levels) cell size of each level."""
    geoms: np.ndarray
    """(n, levels) geom ids."""
    parent: np.ndarray
    """(n,) index of each tile's parent among the next coarser tier's tiles (0 for the coarsest)."""
    finest: bool
    """The finest tier, whose first level is the map itself."""

    @classmethod
    def of(cls, tiles: list[TerrainTile], *, has_parent: bool) -> _Tier:
        boxes = np.stack([t.box for t in tiles])
        corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
        index = np.array([t.index for t in tiles])
        if has_parent:  # the tier above has half as many tiles a side, in the same row-major order
            parent = (index[:, 0] // 2) * (-(-(index[:, 1].max() + 1) // 2)) + index[:, 1] // 2
        else:
            parent = np.zeros(len(tiles), dtype=np.intp)
        return cls(boxes, np.stack([boxes[:, corners[:, a], a] for a in range(3)], axis=-1),
                   np.stack([t.cell_m for t in tiles]), np.stack([t.geoms for t in tiles]),
                   parent, tiles[0].tier == 0)


class TerrainRenderer:
    """Renders the onboard cameras over one terrain; build once, call :meth:`render` per pose."""

    def __init__(self, emap: ElevationMap, camera: CameraConfig, *, lod_pixels: float = LOD_PIXELS) -> None:
        """``lod_pixels`` = 0 draws every visible tile at full resolution (the reference images)."""
        import mujoco

        if not lod_pixels >= 0:
            raise NoeError(f"lod_pixels must be non-negative, got {lod_pixels!r}")
        self._mujoco = mujoco
        self.emap = emap
        self.camera = camera
        self.lod_pixels = float(lod_pixels)
        self.model, self._tiles = build_scene(emap, camera)
        self.data = mujoco.MjData(self.model)
        self._gl = mujoco.GLContext(camera.width, camera.height)
        self._gl.make_current()
        self._context = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_100.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._context)
        self._context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(self.model, maxgeom=len(self._tiles) + 8)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        self._scene.flags[mujoco.mjtRndFlag.mjRND_FOG] = True
        self._option = mujoco.MjvOption()
        self._option.geomgroup[HIDDEN_GROUP] = 0
        self._rect = mujoco.MjrRect(0, 0, camera.width, camera.height)
        self._mjcam = mujoco.MjvCamera()
        self._mjcam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rgb = np.empty((camera.height, camera.width, 3), dtype=np.uint8)
        self._depth = np.empty((camera.height, camera.width), dtype=np.float32)
        self._tiers = [_Tier.of([t for t in self._tiles if t.tier == k], has_parent=k + 1 < len(TIERS))
                       for k in range(len(TIERS))]
        self._all_geoms = np.concatenate([t.geoms.reshape(-1) for t in self._tiers])
        half_h = np.radians(camera.fov_deg) / 2
        self._tan = np.array([np.tan(half_h) * camera.width / camera.height, np.tan(half_h)])
        self._pixel_rad = 2 * half_h / camera.height
        self._far_m = float(self.model.vis.map.zfar * self.model.stat.extent)

    def render(self, position: np.ndarray, quaternion_wxyz: np.ndarray) -> CameraImages:
        """The three images at a body pose (position (3,) world, body-to-world quaternion wxyz)."""
        position = np.asarray(position, dtype=np.float64).reshape(3)
        quaternion_wxyz = np.asarray(quaternion_wxyz, dtype=np.float64).reshape(4)
        if not (np.isfinite(position).all() and np.isfinite(quaternion_wxyz).all()):
            raise NoeError(f"camera pose must be finite, got {position} and {quaternion_wxyz}")
        if np.linalg.norm(quaternion_wxyz) < 1e-9:
            raise NoeError("camera quaternion must not be zero")
        rotations = camera_rotations(quaternion_wxyz, self.camera.tilt_deg)
        self._set_cameras(position, rotations)
        rgb_forward, depth = self._pass(0, position, rotations[0], with_depth=True)
        rgb_tilted, _ = self._pass(1, position, rotations[1], with_depth=False)
        assert depth is not None  # with_depth=True returns it
        return CameraImages(rgb_forward=rgb_forward, rgb_tilted=rgb_tilted, depth_m=depth)

    def _set_cameras(self, position: np.ndarray, rotations: tuple[np.ndarray, np.ndarray]) -> None:
        mujoco = self._mujoco
        for i, rot in enumerate(rotations):
            quat = np.empty(4)
            mujoco.mju_mat2Quat(quat, rot.reshape(-1))
            self.model.cam_pos[i] = position
            self.model.cam_quat[i] = quat
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)

    def full_resolution_geoms(self) -> np.ndarray:
        """Geom ids of the map at full resolution: the finest tier's first level, all its tiles."""
        return self._tiers[0].geoms[:, 0]

    def _show_levels(self, position: np.ndarray, rotation: np.ndarray) -> None:
        """Walk the quadtree from its coarsest tier: a tile whose tier's finest level looks fine
        enough shows the coarsest level that does (if it is inside the frustum), else its children
        decide; the finest tier always shows. A tile wholly beyond the far plane is left out (GL
        would clip all of it): on a map kilometres across, most of the map."""
        tx, ty = self._tan
        planes = np.array([[1, 0, -tx], [-1, 0, -tx], [0, 1, -ty], [0, -1, -ty], [0, 0, -1]]) @ rotation.T
        self.model.geom_group[self._all_geoms] = HIDDEN_GROUP
        split = None  # per tile of the tier above: its children decide
        for tier in reversed(self._tiers):
            reached = np.ones(len(tier.parent), dtype=bool) if split is None else split[tier.parent]
            offsets = tier.corners - position
            inside = np.einsum("pk,nck->npc", planes, offsets) >= 0  # (n, planes, 8)
            nearest_depth = (offsets @ -rotation[:, 2]).min(axis=1)  # along the optical axis
            visible = inside.any(axis=2).all(axis=1) & (nearest_depth <= self._far_m)
            nearest = np.clip(position, tier.boxes[:, 0], tier.boxes[:, 1])
            distance = np.linalg.norm(nearest - position, axis=1)
            fine_enough = tier.cell_m <= self.lod_pixels * self._pixel_rad * distance[:, None]
            if tier.finest:
                fine_enough[:, 0] = True  # full resolution is always fine enough
            shown = reached & fine_enough[:, 0] & visible
            split = reached & ~fine_enough[:, 0]
            level = fine_enough.shape[1] - 1 - np.argmax(fine_enough[:, ::-1], axis=1)
            self.model.geom_group[tier.geoms[shown, level[shown]]] = 0

    def _pass(self, camera_id: int, position: np.ndarray, rotation: np.ndarray, *,
              with_depth: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """One render of model camera ``camera_id``; RGB and (optionally) depth from the same pass."""
        mujoco = self._mujoco
        self._gl.make_current()
        self._show_levels(position, rotation)
        self._mjcam.fixedcamid = camera_id
        mujoco.mjv_updateScene(self.model, self.data, self._option, None, self._mjcam,
                               mujoco.mjtCatBit.mjCAT_ALL.value, self._scene)
        mujoco.mjr_render(self._rect, self._scene, self._context)
        mujoco.mjr_readPixels(self._rgb, self._depth if with_depth else None, self._rect, self._context)
        rgb = np.flipud(self._rgb).copy()  # GL rows run bottom-up
        if not with_depth:
            return rgb, None
        return rgb, self._linear_depth(np.flipud(self._depth))

    def _linear_depth(self, buffer: np.ndarray) -> np.ndarray:
        """Reversed-Z depth buffer to planar metres (as MuJoCo's own renderer does), clipped."""
        extent = self.model.stat.extent
        near = np.float32(self.model.vis.map.znear * extent)
        far = np.float32(self.model.vis.map.zfar * extent)
        c = -(far + near) / (far - near)
        d = -(np.float32(2) * far * near) / (far - near)
        c, d = np.float32(-0.5) * c - np.float32(0.5), np.float32(-0.5) * d
        depth = d / (buffer.astype(np.float64) + c)
        return np.clip(depth, near, self.camera.max_depth_m).astype(np.float32)

    def close(self) -> None:
        """Free the GL context; the renderer cannot be used afterwards."""
        if self._context is not None:
            self._context.free()
            self._context = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None

    def __enter__(self) -> TerrainRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
