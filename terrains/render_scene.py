"""The MuJoCo scene of a terrain: textured heightfield tiles at several levels of detail, sun, sky.

The software rasteriser on these machines is bound by triangle count: one heightfield of the
821 x 821 default map is 1.3 million triangles per pass. So the map is cut into square tiles, each
present at several levels of detail (separate hfield geoms, 1, 2, 4, 8 or 16 cells per step);
per render pass :class:`terrains.rendering.TerrainRenderer` shows, for each part of the map inside
the camera's frustum, the coarsest level whose cells still look smaller than ``lod_pixels``
pixels from the camera, and hides the rest. Level 1 is the map itself, so near terrain, which
fills most pixels, renders at full resolution.

The tiles form a three-tier quadtree (``TIERS``): the fine levels come in small tiles, the coarse
ones in large tiles. Small fine tiles keep full resolution to the few metres around the camera
that need it (with one tile size for all levels, four fifths of a pass's triangles were
full-resolution cells the camera saw from too far or not at all); large coarse tiles keep the
number of geoms down, and each geom costs the rasteriser about as much as 300 triangles. A tile
is drawn when its own tier's finest level is fine enough, else its four children are considered.

Every level of a tile covers the same square, the tile grown by its tier's widest step (clipped
at the map's edge), so its levels share one texture and one material: MuJoCo allows at most 999
materials with a skybox, and one per level would not fit the small tiles. The overlap also covers
the crack that would otherwise open, where a fine tile meets a coarse one, onto the heightfields'
dark side walls.

The texture (colour by elevation and slope, baked hill shade, value noise) is one image over
the whole map, cut into the tiles' pieces; its noise has a fixed seed, so the same terrain
always renders the same images.

A map kilometres across needs nothing else: its tiles grow until their materials fit, and the
renderer leaves out every tile wholly beyond the far plane (``SKY_DISTANCE_FACTOR`` x
``max_depth_m``), so a pass costs what the camera sees, not the map's size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import CameraConfig
from .elevation_map import ElevationMap, bilinear

NEAR_M = 0.2
"""Near clipping plane; the aircraft never flies that close to the ground."""
SKY_DISTANCE_FACTOR = 4.0
"""Far plane over ``max_depth_m``: MuJoCo draws its skybox at a fixed fraction of the far plane,
so it must lie well beyond ``max_depth_m`` at every pixel for sky to clip to exactly that value."""
TIERS = ((1, 2), (4, 8), (16,))
"""Grid steps of the levels of detail drawn at each tile size, finest tier first; tier k's tiles are
2^k base tiles across."""
LOD_STEPS = tuple(step for tier in TIERS for step in tier)
"""Grid steps of all levels of detail."""
BASE_TILE_CELLS = 32
"""Cells along a finest-tier tile's side, grown until a large map's materials fit (the last tile
of a row or column may be shorter)."""
TILE_GROWTH_CELLS = 8
"""Growth step of the finest tiles on a large map: small, since a pass draws the tiles near the
camera whole at full resolution (doubling drew 40 % more triangles on a 2001 x 2001 map), and 8
so that every tier's tiles hold whole cells of its coarsest level (8 on 2 x 8k, 16 on 4 x 8k)."""
MAX_MATERIALS = 999
"""MuJoCo's limit with a skybox: one material per tile."""
MAX_TEXTURE_PX = 1024
"""Texels along the texture's longer side at most (1 per cell on the 820 m map, 2 on small maps)."""
SUN_DIRECTION = (-0.45, -0.35, -0.82)
"""Direction the sunlight travels (from the north-east, high), world frame."""
SKY_ZENITH = (0.36, 0.55, 0.85)
SKY_HORIZON = (0.78, 0.85, 0.93)
HIDDEN_GROUP = 5
"""Geom group of the levels of detail a pass does not show (switched off in the render options)."""


@dataclass(frozen=True)
class TerrainTile:
    """One square of the map and the geoms of its tier's levels of detail."""

    tier: int
    """Index into ``TIERS``."""
    index: tuple[int, int]
    """(row, column) of the tile in its tier's grid."""
    cells: tuple[int, int, int, int]
    """(first row, last row, first column, last column) of the map's nodes it stands for, before
    the overlap."""
    box: np.ndarray
    """(2, 3) lower and upper corner of what its levels cover, world metres (z over its heights)."""
    cell_m: np.ndarray
    """(len(TIERS[tier]),) largest cell size of each level, metres, finest first."""
    geoms: np.ndarray
    """(len(TIERS[tier]),) geom ids of the levels, finest first."""


def build_scene(emap: ElevationMap, camera: CameraConfig):  # -> tuple[mujoco.MjModel, list[TerrainTile]]
    """Compile the scene: tiles, sky, sun, fog and the two cameras (``forward`` = 0, ``tilted`` = 1)."""
    import mujoco

    spec = mujoco.MjSpec()
    _visual(spec, emap, camera)
    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                     rgb1=list(SKY_ZENITH), rgb2=list(SKY_HORIZON), width=256, height=256)
    image, texels_per_cell = terrain_texture(emap)
    ny, nx = emap.shape
    base = tile_cells(emap.shape)
    pending = []
    for tier, steps in enumerate(TIERS):
        cells = base << tier
        for i0 in range(0, ny - 1, cells):
            for j0 in range(0, nx - 1, cells):
                i1, j1 = min(i0 + cells, ny - 1), min(j0 + cells, nx - 1)
                box, cell_m, names = _add_tile(spec, emap, image, texels_per_cell, (i0, i1, j0, j1), steps)
                pending.append((tier, (i0 // cells, j0 // cells), (i0, i1, j0, j1), box, cell_m, names))
    spec.worldbody.add_light(type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, castshadow=False,
                             dir=list(SUN_DIRECTION), pos=[0, 0, emap.z_max + 100],
                             diffuse=[0.75, 0.72, 0.65], ambient=[0.1, 0.1, 0.12], specular=[0, 0, 0])
    for name in ("forward", "tilted"):
        spec.worldbody.add_camera(name=name, fovy=camera.fov_deg, pos=[0, 0, 0], quat=[1, 0, 0, 0])
    model = spec.compile()
    tiles = [TerrainTile(tier, index, cells, box, cell_m, np.array([model.geom(name).id for name in names]))
             for tier, index, cells, box, cell_m, names in pending]
    return model, tiles


def tile_cells(shape: tuple[int, int]) -> int:
    """Side of the finest tier's tiles: ``BASE_TILE_CELLS``, grown by ``TILE_GROWTH_CELLS`` until the
    tiles of all tiers (one material each) fit MuJoCo's limit."""
    cells = BASE_TILE_CELLS
    while sum(-(-(shape[0] - 1) // (cells << k)) * -(-(shape[1] - 1) // (cells << k))
              for k in range(len(TIERS))) > MAX_MATERIALS:
        cells += TILE_GROWTH_CELLS
    return cells


def _visual(spec, emap: ElevationMap, camera: CameraConfig) -> None:
    sx, sy = emap.size_m
    extent = float(max(sx, sy, camera.max_depth_m))
    spec.stat.extent = extent
    spec.stat.center = [sx / 2, sy / 2, emap.z_mean]
    vis = spec.visual
    vis.global_.offwidth, vis.global_.offheight = camera.width, camera.height
    vis.global_.fovy = camera.fov_deg
    vis.quality.offsamples = 0
    vis.quality.numquads = 1  # the heightfields' bottoms, which no camera above them sees: 2 triangles, not 32
    vis.map.znear = NEAR_M / extent
    vis.map.zfar = SKY_DISTANCE_FACTOR * camera.max_depth_m / extent
    vis.map.fogstart = 0.25 * camera.max_depth_m / extent
    vis.map.fogend = 2.5 * camera.max_depth_m / extent
    vis.rgba.fog = [*SKY_HORIZON, 1.0]
    vis.rgba.haze = [*SKY_HORIZON, 1.0]
    vis.headlight.ambient = [0.35, 0.35, 0.35]
    vis.headlight.diffuse = [0.15, 0.15, 0.15]
    vis.headlight.specular = [0.0, 0.0, 0.0]


def _add_tile(spec, emap: ElevationMap, image: np.ndarray, texels_per_cell: int,
              cells: tuple[int, int, int, int], steps: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Add one tile's level-of-detail geoms, sharing one texture piece; return box, cell sizes, names.

    Every level covers the tile grown by the widest of ``steps`` (clipped at the map's edge). The
    geoms thus share their centre, and MuJoCo maps a texture onto a heightfield from its centre
    (with ``texuniform`` in metres, whatever the geom's size), so one material serves all of them.
    """
    import mujoco

    i0, i1, j0, j1 = cells
    ny, nx = emap.shape
    res, k = emap.resolution_m, texels_per_cell
    pad = max(steps)
    a0, a1 = max(i0 - pad, 0), min(i1 + pad, ny - 1)
    b0, b1 = max(j0 - pad, 0), min(j1 + pad, nx - 1)
    hx, hy = (b1 - b0) * res / 2, (a1 - a0) * res / 2
    name = f"tile_{i0}_{j0}_from_{steps[0]}"
    texture = _framed(np.flipud(image[a0 * k:a1 * k + 1, b0 * k:b1 * k + 1]))  # rows run north to south
    spec.add_texture(name=name, type=mujoco.mjtTexture.mjTEXTURE_2D, width=texture.shape[1],
                     height=texture.shape[0], nchannel=3).data = texture.tobytes()
    # texuniform: texture coordinate = 0.5 * texrepeat * metres from the centre; one texel per node.
    repeat = [2 * k / (res * texture.shape[1]), 2 * k / (res * texture.shape[0])]
    material = spec.add_material(name=name, texrepeat=repeat, texuniform=True, specular=0.0, shininess=0.0,
                                 reflectance=0.0)
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = name
    names, cell_m = [], []
    for step in steps:
        sj, si = _divisor_at_most(b1 - b0, step), _divisor_at_most(a1 - a0, step)
        z = emap.elevations[a0:a1 + 1:si, b0:b1 + 1:sj].astype(np.float64)
        z_lo, relief = float(z.min()), max(float(z.max() - z.min()), 1e-3)
        level = f"{name}_{step}"
        hfield = spec.add_hfield(name=level, nrow=z.shape[0], ncol=z.shape[1], size=[hx, hy, relief, 1.0])
        hfield.userdata = ((z - z_lo) / relief).reshape(-1).astype(np.float32)
        spec.worldbody.add_geom(name=level, type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname=level, material=name,
                                group=HIDDEN_GROUP, pos=[b0 * res + hx, a0 * res + hy, z_lo])
        names.append(level)
        cell_m.append(max(si, sj) * res)
    block = emap.elevations[a0:a1 + 1, b0:b1 + 1]
    box = np.array([[b0 * res, a0 * res, float(block.min())], [b1 * res, a1 * res, float(block.max())]])
    return box, np.array(cell_m), names


def _framed(piece: np.ndarray) -> np.ndarray:
    """The piece framed by its own mirror images, its centre at the centre of the texture.

    MuJoCo maps a heightfield's centre to the middle of its texture and wraps beyond the edges, so
    the piece lies in the middle half (with an odd side the frame is one texel narrower, so the
    centre texel of the piece sits on the texture's centre). GL filtering at a tile's edge then
    blends in the edge's own colour instead of the opposite edge's, which would draw a seam.
    """
    rows, cols = piece.shape[:2]
    fr, fc = rows // 2, cols // 2
    wide = np.concatenate([piece[:, fc - 1::-1], piece, piece[:, :cols - fc - 1:-1]], axis=1)
    return np.ascontiguousarray(np.concatenate([wide[fr - 1::-1], wide, wide[:rows - fr - 1:-1]], axis=0))


def _divisor_at_most(n: int, step: int) -> int:
    """The largest power-of-two step <= ``step`` that divides ``n`` cells (so edges stay on nodes)."""
    while n % step:
        step //= 2
    return step


def terrain_texture(emap: ElevationMap) -> tuple[np.ndarray, int]:
    """(rows, cols, 3) uint8 ground colours, row 0 at the southern edge, and texels per cell.

    Colour follows what a camera sees on hills: meadow in the valleys with darker forest
    patches, dry grass higher up, bare rock on steep slopes and snow on the top few percent.
    """
    ny, nx = emap.shape
    scale = max(1, MAX_TEXTURE_PX // max(nx - 1, ny - 1))
    scale = min(scale, 2)
    rows, cols = (ny - 1) * scale + 1, (nx - 1) * scale + 1
    u, v = np.meshgrid(np.linspace(0, nx - 1, cols, dtype=np.float32), np.linspace(0, ny - 1, rows, dtype=np.float32))
    z = np.asarray(bilinear(emap.elevations, 1.0, u, v), dtype=np.float32)
    gx, gy = (np.asarray(bilinear(g, 1.0, u, v), dtype=np.float32) for g in emap.gradient)
    slope = np.arctan(np.hypot(gx, gy))
    height = (z - emap.z_min) / max(emap.z_max - emap.z_min, 1e-3)
    rng = np.random.default_rng(0)
    texels_per_m = scale / emap.resolution_m
    fine = _value_noise(rng, rows, cols, 2 * texels_per_m) * 0.6 + _value_noise(rng, rows, cols, 8 * texels_per_m) * 0.4
    patches = _value_noise(rng, rows, cols, 30 * texels_per_m)

    meadow, forest = np.array([0.36, 0.55, 0.22], np.float32), np.array([0.16, 0.33, 0.14], np.float32)
    dry, rock = np.array([0.62, 0.58, 0.36], np.float32), np.array([0.47, 0.44, 0.41], np.float32)
    snow = np.array([0.93, 0.94, 0.96], np.float32)
    colour = meadow + (forest - meadow) * _smooth(patches + 0.3 * (fine - 0.5), 0.55, 0.62)[..., None]
    colour += (dry - colour) * _smooth(height + 0.15 * (fine - 0.5), 0.55, 0.8)[..., None]
    colour += (rock - colour) * _smooth(slope + 0.2 * (fine - 0.5), 0.5, 0.8)[..., None]
    colour += (snow - colour) * (_smooth(height, 0.88, 0.95) * (slope < 0.6))[..., None]
    sun = -np.asarray(SUN_DIRECTION, np.float32) / np.linalg.norm(SUN_DIRECTION)
    lit = (-gx * sun[0] - gy * sun[1] + sun[2]) / np.sqrt(gx * gx + gy * gy + 1)
    colour *= ((0.75 + 0.25 * np.clip(lit, 0, 1)) * (0.85 + 0.3 * fine))[..., None]
    return (np.clip(colour, 0, 1) * 255).astype(np.uint8), scale


def _smooth(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    t = np.clip((x - lo) / (hi - lo), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _value_noise(rng: np.random.Generator, rows: int, cols: int, cell_px: float) -> np.ndarray:
    """Smooth random field, mean 0.5 and spread about 0.15, with features ``cell_px`` texels across."""
    from scipy.ndimage import gaussian_filter

    field = gaussian_filter(rng.standard_normal((rows, cols), dtype=np.float32), sigma=cell_px / 2, mode="wrap")
    return np.clip(0.5 + 0.15 * (field - field.mean()) / max(float(field.std()), 1e-12), 0.0, 1.0)
