"""Camera rendering of a terrain with MuJoCo: the onboard forward RGB, tilted RGB and forward depth.

The paper renders its images in Isaac Sim (Section 3.1); we build a MuJoCo scene in memory from
the elevation map instead and render offscreen (``MUJOCO_GL=egl``). One :class:`TerrainRenderer`
holds one model and one GL context and is reused for every pose, because building the scene and
uploading a full-resolution heightfield costs far more than a frame.

Choices (also in README, "Method"):

- The terrain is one heightfield at the map's full resolution, so rendered depth agrees with the
  elevation map that the expert and the losses use. No trees or clutter geometry: they would be
  obstacles the elevation map does not know about, so the labels and the images would disagree.
  Instead the texture carries the cues: colour by elevation and slope (meadow, forest patches,
  dry grass, rock, snow near the summits), a baked hill shade, value noise, and a directional
  sun; a gradient sky and distance fog give the horizon and aerial perspective.
- Depth is the forward camera's planar distance along its optical axis in metres (what a depth
  camera reports), sky and anything beyond ``CameraConfig.max_depth_m`` clipped to that value.
  RGB and depth come from the same single-sample pass (``offsamples = 0``), so they agree exactly.
- Shadows are off: they cost three times the frame time on the software rasteriser.
- The texture noise has a fixed seed, so the same terrain always renders the same images.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import CameraConfig, rotation_matrix
from .elevation_map import ElevationMap, bilinear
from .errors import NoeError

NEAR_M = 0.2
"""Near clipping plane; the aircraft never flies closer than metres to the ground."""
SKY_DISTANCE_FACTOR = 4.0
"""Far plane over ``max_depth_m``: MuJoCo draws its skybox at a fixed fraction of the far plane,
so it must lie well beyond ``max_depth_m`` at every pixel for sky to clip to exactly that value."""
TEXELS_PER_CELL = 2
"""Texture texels per grid cell along each axis, for detail below the grid spacing."""
MAX_TEXTURE_PX = 2048
"""Largest texture side, so that a large map stays within GL limits."""
SUN_DIRECTION = (-0.45, -0.35, -0.82)
"""Direction the sunlight travels (from the north-east, high), world frame."""
SKY_ZENITH = (0.36, 0.55, 0.85)
SKY_HORIZON = (0.78, 0.85, 0.93)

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
    tilt = np.radians(tilt_deg)
    c, s = np.cos(tilt), np.sin(tilt)
    pitch_down = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # about body y (left)
    return body @ BODY_TO_MUJOCO_CAMERA, body @ pitch_down @ BODY_TO_MUJOCO_CAMERA


class TerrainRenderer:
    """Renders the onboard cameras over one terrain; build once, call :meth:`render` per pose."""

    def __init__(self, emap: ElevationMap, camera: CameraConfig) -> None:
        import mujoco

        self._mujoco = mujoco
        self.emap = emap
        self.camera = camera
        self.model = _build_model(emap, camera)
        self.data = mujoco.MjData(self.model)
        self._gl = mujoco.GLContext(camera.width, camera.height)
        self._gl.make_current()
        self._context = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_100.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._context)
        self._context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(self.model, maxgeom=16)
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        self._scene.flags[mujoco.mjtRndFlag.mjRND_FOG] = True
        self._option = mujoco.MjvOption()
        self._rect = mujoco.MjrRect(0, 0, camera.width, camera.height)
        self._mjcam = mujoco.MjvCamera()
        self._mjcam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rgb = np.empty((camera.height, camera.width, 3), dtype=np.uint8)
        self._depth = np.empty((camera.height, camera.width), dtype=np.float32)

    def render(self, position: np.ndarray, quaternion_wxyz: np.ndarray) -> CameraImages:
        """The three images at a body pose (position (3,) world, body-to-world quaternion wxyz)."""
        position = np.asarray(position, dtype=np.float64).reshape(3)
        quaternion_wxyz = np.asarray(quaternion_wxyz, dtype=np.float64).reshape(4)
        if not (np.isfinite(position).all() and np.isfinite(quaternion_wxyz).all()):
            raise NoeError(f"camera pose must be finite, got {position} and {quaternion_wxyz}")
        if np.linalg.norm(quaternion_wxyz) < 1e-9:
            raise NoeError("camera quaternion must not be zero")
        forward, tilted = camera_rotations(quaternion_wxyz, self.camera.tilt_deg)
        self._set_cameras(position, (forward, tilted))
        rgb_forward, depth = self._pass(0, with_depth=True)
        rgb_tilted, _ = self._pass(1, with_depth=False)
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

    def _pass(self, camera_id: int, *, with_depth: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """One render of model camera ``camera_id``; RGB and (optionally) depth from the same pass."""
        mujoco = self._mujoco
        self._gl.make_current()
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


def _build_model(emap: ElevationMap, camera: CameraConfig):  # -> mujoco.MjModel
    """The scene: heightfield terrain with its texture, sun, sky, fog and the two cameras."""
    import mujoco

    spec = mujoco.MjSpec()
    sx, sy = emap.size_m
    ny, nx = emap.shape
    relief = max(emap.z_max - emap.z_min, 1e-3)
    extent = float(max(sx, sy, camera.max_depth_m))
    spec.stat.extent = extent
    spec.stat.center = [sx / 2, sy / 2, emap.z_mean]
    vis = spec.visual
    vis.global_.offwidth, vis.global_.offheight = camera.width, camera.height
    vis.global_.fovy = camera.fov_deg
    vis.quality.offsamples = 0
    vis.map.znear = NEAR_M / extent
    vis.map.zfar = SKY_DISTANCE_FACTOR * camera.max_depth_m / extent
    vis.map.fogstart = 0.25 * camera.max_depth_m / extent
    vis.map.fogend = 2.5 * camera.max_depth_m / extent
    vis.rgba.fog = [*SKY_HORIZON, 1.0]
    vis.rgba.haze = [*SKY_HORIZON, 1.0]
    vis.headlight.ambient = [0.35, 0.35, 0.35]
    vis.headlight.diffuse = [0.15, 0.15, 0.15]
    vis.headlight.specular = [0.0, 0.0, 0.0]

    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                     rgb1=list(SKY_ZENITH), rgb2=list(SKY_HORIZON), width=256, height=256)
    image = terrain_texture(emap)
    ground = spec.add_texture(name="ground", type=mujoco.mjtTexture.mjTEXTURE_2D,
                              width=image.shape[1], height=image.shape[0], nchannel=3)
    ground.data = np.ascontiguousarray(np.flipud(image)).tobytes()
    material = spec.add_material(name="ground", texrepeat=[1, 1], texuniform=False,
                                 specular=0.0, shininess=0.0, reflectance=0.0)
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "ground"

    heights = (emap.elevations.astype(np.float64) - emap.z_min) / relief
    hfield = spec.add_hfield(name="terrain", nrow=ny, ncol=nx, size=[sx / 2, sy / 2, relief, 1.0])
    hfield.userdata = heights.reshape(-1).astype(np.float32)
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="terrain",
                            material="ground", pos=[sx / 2, sy / 2, emap.z_min])
    spec.worldbody.add_light(type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, castshadow=False,
                             dir=list(SUN_DIRECTION), pos=[sx / 2, sy / 2, emap.z_max + 100],
                             diffuse=[0.75, 0.72, 0.65], ambient=[0.1, 0.1, 0.12], specular=[0, 0, 0])
    for name in ("forward", "tilted"):
        spec.worldbody.add_camera(name=name, fovy=camera.fov_deg, pos=[0, 0, 0], quat=[1, 0, 0, 0])
    return spec.compile()


def terrain_texture(emap: ElevationMap) -> np.ndarray:
    """(rows, cols, 3) uint8 ground colours, row 0 at the southern edge (like the grid).

    Colour follows what a camera sees on hills: meadow in the valleys with darker forest
    patches, dry grass higher up, bare rock on steep slopes and snow on the top few percent.
    """
    ny, nx = emap.shape
    scale = max(1, min(TEXELS_PER_CELL, MAX_TEXTURE_PX // max(nx, ny)))
    rows, cols = (ny - 1) * scale + 1, (nx - 1) * scale + 1
    u = np.linspace(0, nx - 1, cols) * emap.resolution_m
    v = np.linspace(0, ny - 1, rows) * emap.resolution_m
    X, Y = np.meshgrid(u, v)
    z = np.asarray(emap.elevation(X, Y))
    gx, gy = (np.asarray(_upsample(g, rows, cols)) for g in emap.gradient)
    slope = np.arctan(np.hypot(gx, gy))
    height = (z - emap.z_min) / max(emap.z_max - emap.z_min, 1e-3)
    rng = np.random.default_rng(0)
    texels_per_m = scale / emap.resolution_m
    fine = _value_noise(rng, rows, cols, 2 * texels_per_m) * 0.6 + _value_noise(rng, rows, cols, 8 * texels_per_m) * 0.4
    patches = _value_noise(rng, rows, cols, 30 * texels_per_m)

    meadow, forest = np.array([0.36, 0.55, 0.22]), np.array([0.16, 0.33, 0.14])
    dry, rock, snow = np.array([0.62, 0.58, 0.36]), np.array([0.47, 0.44, 0.41]), np.array([0.93, 0.94, 0.96])
    colour = meadow + (forest - meadow) * _smooth(patches + 0.3 * (fine - 0.5), 0.55, 0.62)[..., None]
    colour = colour + (dry - colour) * _smooth(height + 0.15 * (fine - 0.5), 0.55, 0.8)[..., None]
    colour = colour + (rock - colour) * _smooth(slope + 0.2 * (fine - 0.5), 0.5, 0.8)[..., None]
    colour = colour + (snow - colour) * (_smooth(height, 0.88, 0.95) * (slope < 0.6))[..., None]
    normal = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    shade = 0.75 + 0.25 * np.clip(normal @ -np.asarray(SUN_DIRECTION) / np.linalg.norm(SUN_DIRECTION), 0, 1)
    colour = colour * (shade * (0.85 + 0.3 * fine))[..., None]
    return (np.clip(colour, 0, 1) * 255).astype(np.uint8)


def _smooth(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    t = np.clip((x - lo) / (hi - lo), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _upsample(grid: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """Bilinear resize of a node grid onto ``rows x cols`` nodes spanning the same extent."""
    ny, nx = grid.shape
    u, v = np.meshgrid(np.linspace(0, nx - 1, cols), np.linspace(0, ny - 1, rows))
    return np.asarray(bilinear(grid, 1.0, u, v))


def _value_noise(rng: np.random.Generator, rows: int, cols: int, cell_px: float) -> np.ndarray:
    """Smooth random field, mean 0.5 and spread about 0.15, with features ``cell_px`` texels across."""
    from scipy.ndimage import gaussian_filter

    field = gaussian_filter(rng.standard_normal((rows, cols)), sigma=cell_px / 2, mode="wrap")
    return np.clip(0.5 + 0.15 * (field - field.mean()) / max(field.std(), 1e-12), 0.0, 1.0)
