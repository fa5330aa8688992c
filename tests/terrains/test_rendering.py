"""The MuJoCo camera renderer: depth agrees with ray casting the map, the tilt is real, images repeat."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from terrains import ElevationMap, NoeError, generate_terrain
from terrains.camera import CameraConfig, camera_rays, quaternion_from_euler, rotation_matrix, tilt_rotation
from terrains.render_scene import terrain_texture
from terrains.rendering import TerrainRenderer, camera_rotations

CAMERA = CameraConfig(width=48, height=32, fov_deg=70.0, max_depth_m=400.0)


@pytest.fixture(scope="module")
def hills_renderer(small_terrain: ElevationMap):
    with TerrainRenderer(small_terrain, CAMERA) as renderer:
        yield renderer


@pytest.fixture(scope="module")
def flat_renderer(flat_terrain: ElevationMap):
    with TerrainRenderer(flat_terrain, CAMERA) as renderer:
        yield renderer


def ray_cast_depth(emap: ElevationMap, position: np.ndarray, rotation: np.ndarray,
                   camera: CameraConfig) -> np.ndarray:
    """Planar depth per pixel by marching rays through the elevation map; NaN where none hits."""
    f = (camera.height / 2) / np.tan(np.radians(camera.fov_deg) / 2)
    cols, rows = np.meshgrid(np.arange(camera.width) + 0.5, np.arange(camera.height) + 0.5)
    local = np.stack([(cols - camera.width / 2) / f, (camera.height / 2 - rows) / f,
                      -np.ones_like(cols)], axis=-1).reshape(-1, 3)  # MuJoCo camera: -z forward, planar depth 1
    directions = local @ rotation.T
    steps = np.arange(0.0, camera.max_depth_m, 0.25)
    depth = np.full(len(directions), np.nan)
    for k, d in enumerate(directions):
        pts = position + steps[:, None] * d
        gap = pts[:, 2] - np.asarray(emap.elevation(pts[:, 0], pts[:, 1]))
        below = (gap < 0) & np.asarray(emap.contains(pts[:, 0], pts[:, 1]))
        if below.any():
            i = int(np.argmax(below))  # refine between the last step above and the first below
            depth[k] = steps[i - 1] + (steps[i] - steps[i - 1]) * gap[i - 1] / (gap[i - 1] - gap[i])
    return depth.reshape(camera.height, camera.width)


def test_depth_agrees_with_ray_casting(hills_renderer: TerrainRenderer, small_terrain: ElevationMap):
    position = np.array([15.0, 30.0, float(small_terrain.elevation(15.0, 30.0)) + 8.0])
    quaternion = quaternion_from_euler(0.1, -0.15, 0.6)
    images = hills_renderer.render(position, quaternion)
    forward, _ = camera_rotations(quaternion, CAMERA.tilt_deg)
    expected = ray_cast_depth(small_terrain, position, forward, CAMERA)
    hit = np.isfinite(expected)
    assert hit.mean() > 0.5, "the pose should look at the hills"
    relative = np.abs(images.depth_m[hit] - expected[hit]) / expected[hit]
    # Silhouette pixels may straddle a hill's edge; the rest must agree within a few percent.
    assert np.median(relative) < 0.02
    assert np.mean(relative < 0.05) > 0.9


def test_depth_agrees_with_ray_casting_far_away_where_tiles_are_coarser():
    """On a 400 m map most of the view is drawn from coarser levels of detail; depth still agrees."""
    emap = generate_terrain(seed=3, size_m=400.0, relief_m=40.0, resolution_m=1.0)
    position = np.array([30.0, 40.0, float(emap.elevation(30.0, 40.0)) + 12.0])
    quaternion = quaternion_from_euler(0.0, 0.0, 0.8)
    with TerrainRenderer(emap, CAMERA) as renderer:
        images = renderer.render(position, quaternion)
    depth = images.depth_m
    forward, _ = camera_rotations(quaternion, CAMERA.tilt_deg)
    expected = ray_cast_depth(emap, position, forward, CAMERA)
    hit = np.isfinite(expected)
    far = hit & (expected > 80.0)  # 2 m cells or coarser at this image size
    assert far.sum() > 0.25 * hit.sum()
    for where in (hit, far):
        relative = np.abs(depth[where] - expected[where]) / expected[where]
        assert np.median(relative) < 0.02
        assert np.mean(relative < 0.05) > 0.9
    with TerrainRenderer(emap, CAMERA, lod_pixels=0.0) as full:
        reference = full.render(position, quaternion)
    # Coarse levels only where their cells are under a pixel: images match full resolution closely.
    assert np.abs(reference.rgb_forward.astype(int) - images.rgb_forward.astype(int)).mean() < 3.0
    assert np.median(np.abs(reference.depth_m - depth) / reference.depth_m) < 0.01


def test_tilted_camera_looks_thirty_degrees_lower(flat_renderer: TerrainRenderer, flat_terrain: ElevationMap):
    position = np.array([10.0, 50.0, 10.0 + 12.0])
    level = flat_renderer.render(position, quaternion_from_euler(0.0, 0.0, 0.0))
    nose_down = flat_renderer.render(position, quaternion_from_euler(0.0, np.radians(-30.0), 0.0))
    # The tilted camera of a level aircraft is the forward camera of one pitched 30 degrees down ...
    assert np.abs(level.rgb_tilted.astype(int) - nose_down.rgb_forward.astype(int)).mean() < 1.0
    # ... whose optical axis meets flat ground 12 m below at 12 / sin(30 deg) = 24 m.
    h, w = CAMERA.height // 2, CAMERA.width // 2
    centre = nose_down.depth_m[h - 1:h + 1, w - 1:w + 1].mean()
    assert centre == pytest.approx(24.0, rel=0.02)
    # Level over flat ground (90 m of it ahead): sky fills the upper half, ground the lowest quarter.
    assert np.all(level.depth_m[: h - 1] == CAMERA.max_depth_m)
    assert np.all(level.depth_m[h + h // 2:] < 90.0)


def test_camera_rays_give_the_rendered_depth_over_flat_ground(flat_renderer: TerrainRenderer):
    """``camera_rays`` (what the policy's depth branch may read) are the renderer's pixel rays: over
    flat ground 12 m below, each ground pixel's planar depth is 12 / -z of its world ray, times the
    ray's cosine to the optical axis."""
    rays = camera_rays(CAMERA)
    assert rays.shape == (2, CAMERA.height, CAMERA.width, 3)
    assert np.allclose(np.linalg.norm(rays, axis=-1), 1.0)
    roll, pitch = 0.25, -0.35
    quaternion = quaternion_from_euler(roll, pitch, 0.7)
    body = rotation_matrix(quaternion)
    world = rays[0] @ body.T  # (H, W, 3)
    axis = camera_rotations(quaternion, CAMERA.tilt_deg)[0][:, 2] * -1  # the forward camera's optical axis
    position = np.array([30.0, 50.0, 22.0])
    images = flat_renderer.render(position, quaternion)
    hit = position + 12.0 / -np.minimum(world[..., 2:], -1e-6) * world
    down = (world[..., 2] < -0.05) & np.all((hit[..., :2] > 2.0) & (hit[..., :2] < 98.0), axis=-1)  # ground in the map
    expected = 12.0 / -world[..., 2] * (world @ axis)
    relative = np.abs(images.depth_m[down] - expected[down]) / expected[down]
    assert down.mean() > 0.3 and np.median(relative) < 0.01 and relative.max() < 0.05
    # the tilted camera's rays are the forward ones pitched down about the body's y
    assert np.allclose(rays[1] @ body.T, world @ (body @ tilt_rotation(CAMERA.tilt_deg) @ body.T).T)
    tilted_axis = camera_rotations(quaternion, CAMERA.tilt_deg)[1][:, 2] * -1
    centre = rays[1, CAMERA.height // 2 - 1: CAMERA.height // 2 + 1, CAMERA.width // 2 - 1: CAMERA.width // 2 + 1]
    assert np.allclose((centre @ body.T).mean(axis=(0, 1)) / np.linalg.norm((centre @ body.T).mean(axis=(0, 1))),
                       tilted_axis, atol=1e-3)


def test_images_have_the_contract_shapes_and_repeat(small_terrain: ElevationMap, hills_renderer: TerrainRenderer):
    position = np.array([60.0, 20.0, 40.0])
    quaternion = quaternion_from_euler(0.0, 0.0, 1.2)
    first = hills_renderer.render(position, quaternion)
    assert first.rgb_forward.shape == first.rgb_tilted.shape == (CAMERA.height, CAMERA.width, 3)
    assert first.rgb_forward.dtype == first.rgb_tilted.dtype == np.uint8
    assert first.depth_m.shape == (CAMERA.height, CAMERA.width) and first.depth_m.dtype == np.float32
    assert first.depth_m.max() <= CAMERA.max_depth_m and first.depth_m.min() > 0
    hills_renderer.render(np.array([100.0, 100.0, 60.0]), quaternion_from_euler(0.0, -0.5, 3.0))
    with TerrainRenderer(small_terrain, CAMERA) as other:
        again = other.render(position, quaternion)
    for a, b in ((first.rgb_forward, again.rgb_forward), (first.rgb_tilted, again.rgb_tilted),
                 (first.depth_m, again.depth_m)):
        np.testing.assert_array_equal(a, b)


def test_texture_lies_where_the_map_says(flat_terrain: ElevationMap):
    """Straight down from 50 m with a 90 degree view, the image is the texture of the whole map."""
    camera = CameraConfig(width=64, height=64, fov_deg=90.0)
    with TerrainRenderer(flat_terrain, camera) as renderer:
        image = renderer.render(np.array([50.0, 50.0, 60.0]), quaternion_from_euler(0.0, -np.pi / 2, np.pi / 2))
    texture, texels_per_cell = terrain_texture(flat_terrain)
    centres = (np.arange(64) + 0.5) / 64 * 100.0  # metres; image rows run north to south
    rows = np.round(centres[::-1] * texels_per_cell).astype(int)
    cols = np.round(centres * texels_per_cell).astype(int)
    expected = texture[rows][:, cols, 1].astype(float)
    rendered = image.rgb_forward[..., 1].astype(float)
    assert np.corrcoef(expected.ravel(), rendered.ravel())[0, 1] > 0.9


def test_ground_and_sky_differ_in_colour(flat_renderer: TerrainRenderer):
    images = flat_renderer.render(np.array([10.0, 50.0, 22.0]), quaternion_from_euler(0.0, 0.0, 0.0))
    sky = images.rgb_forward[: CAMERA.height // 2 - 2].reshape(-1, 3).mean(0)
    ground = images.rgb_forward[CAMERA.height // 2 + 2:].reshape(-1, 3).mean(0)
    assert sky[2] > sky[1] > sky[0], "sky is blue"
    assert ground[1] > ground[2], "ground is green"


def test_bad_pose_is_refused(flat_renderer: TerrainRenderer):
    with pytest.raises(NoeError, match="finite"):
        flat_renderer.render(np.array([np.nan, 0.0, 0.0]), np.array([1.0, 0.0, 0.0, 0.0]))
    with pytest.raises(NoeError, match="zero"):
        flat_renderer.render(np.zeros(3), np.zeros(4))


@pytest.mark.parametrize("size", [100, 300])
def test_texture_is_registered_to_the_map_nodes(size: int):
    """Straight down at full resolution, every pixel is the texture sampled where the map says: each
    tile's texture piece has one texel per node, centred on it, whichever tile and level shows it
    (a piece stretched over its tile by half a texel was off by 0.5-0.9 of 255 here)."""
    from scipy.ndimage import map_coordinates

    flat = ElevationMap(np.zeros((size + 1, size + 1), np.float32), 1.0)
    camera = CameraConfig(width=256, height=256, fov_deg=60.0)
    texture, texels_per_cell = terrain_texture(flat)
    height, half = 40.0, 40.0 * np.tan(np.radians(30.0))
    with TerrainRenderer(flat, camera, lod_pixels=0.0) as renderer:
        for cx, cy in ((size / 2, size / 2), (size / 3 + 0.3, size / 2.5 + 0.7)):  # on a tile's centre, off it
            image = renderer.render(np.array([cx, cy, height]), quaternion_from_euler(0.0, -np.pi / 2, np.pi / 2))
            offsets = (np.arange(256) + 0.5) / 256 * 2 * half
            x, y = np.meshgrid(cx - half + offsets, cy + half - offsets)  # image rows run north to south
            expected = np.stack([map_coordinates(texture[..., c].astype(float), [y * texels_per_cell, x * texels_per_cell],
                                                 order=1) for c in range(3)], axis=-1)
            assert np.abs(expected - image.rgb_forward).mean() < 0.35


def test_each_pass_draws_every_part_of_the_map_once_at_most():
    """The quadtree walk shows a tile or its children, never both: no part of the map is drawn by
    two tiles' levels at once (which would z-fight), and the full resolution is only near the camera."""
    from terrains.render_scene import HIDDEN_GROUP

    emap = generate_terrain(seed=3, size_m=400.0, relief_m=40.0, resolution_m=1.0)
    with TerrainRenderer(emap, CAMERA) as renderer:
        rng = np.random.default_rng(1)
        for _ in range(10):
            x, y = rng.uniform(20.0, 380.0, 2)
            position = np.array([x, y, float(emap.elevation(x, y)) + rng.uniform(3.0, 30.0)])
            rotation = camera_rotations(quaternion_from_euler(0.0, rng.uniform(-0.5, 0.2), rng.uniform(-np.pi, np.pi)),
                                        CAMERA.tilt_deg)[0]
            renderer._show_levels(position, rotation)
            drawn = np.zeros(emap.shape, dtype=int)
            full = []
            for tile in renderer._tiles:
                shown = renderer.model.geom_group[tile.geoms] != HIDDEN_GROUP
                assert shown.sum() <= 1
                if shown.any():
                    i0, i1, j0, j1 = tile.cells
                    drawn[i0:i1, j0:j1] += 1
                    if tile.tier == 0 and shown[0]:
                        full.append(np.linalg.norm(np.clip(position, *tile.box) - position))
            assert drawn.max() == 1
            assert drawn.any()
            finest = renderer.lod_pixels * renderer._pixel_rad  # level 2 (2 m cells) is fine from 2 / finest on
            assert max(full, default=0.0) < 2.0 / finest


def test_tiles_grow_until_a_large_map_fits_mujocos_materials():
    from terrains.render_scene import BASE_TILE_CELLS, MAX_MATERIALS, TIERS, build_scene, tile_cells

    assert tile_cells((821, 821)) == BASE_TILE_CELLS
    for shape in ((1101, 1401), (4097, 4097)):
        cells = tile_cells(shape)
        count = sum(-(-(shape[0] - 1) // (cells << k)) * -(-(shape[1] - 1) // (cells << k)) for k in range(len(TIERS)))
        assert count <= MAX_MATERIALS and cells > BASE_TILE_CELLS
    wide = generate_terrain(seed=4, size_m=1100.0, relief_m=30.0, resolution_m=1.0)
    model, tiles = build_scene(wide, CAMERA)  # 32-cell tiles would need 1,650 materials: MuJoCo refuses them
    assert model.nmat == len(tiles) <= MAX_MATERIALS


def test_tiles_beyond_the_far_plane_are_left_out_and_the_images_stay_the_same():
    """On a map larger than the far plane (here 400 m: 4 x max_depth_m), no tile wholly beyond it
    is drawn, and the images are those with every tile of the frustum drawn: GL clips them anyway."""
    from terrains.render_scene import HIDDEN_GROUP

    x = np.arange(301) * 10.0
    X, Y = np.meshgrid(x, x)
    emap = ElevationMap((40 * np.sin(X / 170.0) * np.cos(Y / 230.0) + 0.01 * X).astype(np.float32), 10.0)
    camera = CameraConfig(width=32, height=32, fov_deg=70.0, max_depth_m=100.0)
    position = np.array([200.0, 300.0, float(emap.elevation(200.0, 300.0)) + 20.0])
    quaternion = quaternion_from_euler(0.0, 0.05, 0.6)  # along the map's diagonal, slightly up: 3 km in view
    with TerrainRenderer(emap, camera) as culled, TerrainRenderer(emap, camera) as uncut:
        uncut._far_m = np.inf
        images, reference = culled.render(position, quaternion), uncut.render(position, quaternion)
        for a, b in ((images.rgb_forward, reference.rgb_forward), (images.rgb_tilted, reference.rgb_tilted),
                     (images.depth_m, reference.depth_m)):
            np.testing.assert_array_equal(a, b)
        forward = camera_rotations(quaternion, camera.tilt_deg)[0]
        culled._show_levels(position, forward)
        uncut._show_levels(position, forward)
        drawn = [t for t in culled._tiles if (culled.model.geom_group[t.geoms] != HIDDEN_GROUP).any()]
        corners = np.stack([t.box for t in drawn])
        axis = -forward[:, 2]
        depth = np.array([min((np.array([b[i, 0], b[j, 1], b[k, 2]]) - position) @ axis
                              for i in (0, 1) for j in (0, 1) for k in (0, 1)) for b in corners])
        assert depth.max() <= culled._far_m
        assert (uncut.model.geom_group == 0).sum() > 2 * (culled.model.geom_group == 0).sum()


def big_hills(n: int, resolution_m: float) -> ElevationMap:
    """``n`` x ``n`` nodes of smooth hills, a few hundred metres high, kilometres across."""
    x = np.arange(n) * resolution_m
    X, Y = np.meshgrid(x, x)
    z = 300 * (1 + np.sin(X / 2300.0) * np.cos(Y / 3100.0)) + 120 * np.sin((X + 2 * Y) / 900.0) ** 2
    return ElevationMap(z.astype(np.float32), resolution_m)


@pytest.mark.parametrize(("n", "resolution_m"), [(1001, 30.0), pytest.param(2001, 5.0, marks=pytest.mark.slow)])
def test_a_kilometre_scale_map_compiles_and_its_depth_agrees_with_ray_casting(n: int, resolution_m: float):
    """30 km at 30 m and 10 km at 5 m: the scene fits MuJoCo's materials and renders what the map
    says from a fixed-wing's height (85 m), at a small image size."""
    from terrains.render_scene import MAX_MATERIALS

    emap = big_hills(n, resolution_m)
    camera = CameraConfig(width=16, height=12, fov_deg=70.0, max_depth_m=1000.0)
    x, y = 0.4 * emap.size_m[0], 0.45 * emap.size_m[1]
    position = np.array([x, y, float(emap.elevation(x, y)) + 85.0])
    quaternion = quaternion_from_euler(0.0, -0.25, 2.2)
    with TerrainRenderer(emap, camera) as renderer:
        assert renderer.model.nmat <= MAX_MATERIALS
        images = renderer.render(position, quaternion)
    forward, _ = camera_rotations(quaternion, camera.tilt_deg)
    expected = ray_cast_depth(emap, position, forward, camera)
    hit = np.isfinite(expected)
    assert hit.mean() > 0.5
    relative = np.abs(images.depth_m[hit] - expected[hit]) / expected[hit]
    assert np.median(relative) < 0.02 and np.mean(relative < 0.05) > 0.9
    assert np.all(images.depth_m[~hit] == camera.max_depth_m)


GOLDEN = Path(__file__).with_name("golden_renders.npz")
"""Images of the default terrain made before the renderer learnt kilometre-scale maps."""
GOLDEN_CAMERA = CameraConfig(width=64, height=64)
"""The shipped (``lite``) policies' cameras."""
GOLDEN_LOD_PIXELS = (1.0, 3.0)
"""The training renderer's level of detail, and about what the server's sub-pixel rule picks here."""


def golden_images() -> dict[str, np.ndarray]:
    """The three images at four poses over the default terrain, low and high, level and banked."""
    from terrains import default_terrain

    emap = default_terrain()
    out = {}
    with TerrainRenderer(emap, GOLDEN_CAMERA) as renderer:
        for lod in GOLDEN_LOD_PIXELS:
            renderer.lod_pixels = lod
            for k, (x, y, agl, roll, pitch, yaw) in enumerate(((410, 410, 10, 0, 0, 0.3), (60, 700, 5, 0, -0.3, -0.8),
                                                               (780, 40, 40, 0, -0.1, 2.3), (300, 520, 15, 0.3, 0.1, 4.0))):
                images = renderer.render(np.array([x, y, float(emap.elevation(x, y)) + agl]),
                                         quaternion_from_euler(roll, pitch, yaw))
                for name in ("rgb_forward", "rgb_tilted", "depth_m"):
                    out[f"lod{lod:g}_pose{k}_{name}"] = getattr(images, name)
    return out


def test_the_default_terrain_renders_what_the_shipped_policies_were_trained_on():
    """Pixel for pixel the stored images: the shipped checkpoints' figures depend on them."""
    golden = np.load(GOLDEN)
    images = golden_images()
    assert set(images) == set(golden.files)
    for name, image in images.items():
        np.testing.assert_array_equal(image, golden[name], err_msg=name)


if __name__ == "__main__":
    np.savez_compressed(GOLDEN, **golden_images())
    print(f"wrote {GOLDEN}")
