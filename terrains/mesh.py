"""The terrain as a coloured triangle mesh, for the console and for export (GLB, PLY, OBJ).

Two triangles per grid cell on the node grid, in the map's own frame (metres, z absolute).
Decimation is a regular subsampling of the nodes, which keeps the mesh a height field (no
slivers, no holes) and is exact at the kept nodes; it is chosen to fit a face budget, since a
browser with software WebGL draws about 32k triangles smoothly and a full 820 m map at 1 m is
1.3 million. Vertex colours follow elevation (a hypsometric ramp) and darken with slope, so
ridges and valleys read without lighting.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .atomic import atomic_write_bytes
from .elevation_map import ElevationMap, TerrainError

MESH_SUFFIXES = (".glb", ".ply", ".obj")
"""Mesh file types ``export_mesh`` writes."""
_RAMP = np.array(
    [  # (fraction of relief, r, g, b): valley green, foothill olive, rock brown, summit grey
        (0.00, 52, 110, 58),
        (0.35, 118, 142, 72),
        (0.70, 140, 112, 82),
        (1.00, 220, 216, 210),
    ],
    dtype=np.float64,
)


def decimation_step(shape: tuple[int, int], max_faces: int | None) -> int:
    """The smallest node stride whose mesh has at most ``max_faces`` triangles (or a single cell)."""
    if max_faces is None:
        return 1
    if max_faces < 2:
        raise TerrainError(f"max_faces must be at least 2, got {max_faces}")
    ny, nx = shape
    step = 1
    while 2 * -(-(ny - 1) // step) * -(-(nx - 1) // step) > max_faces and min(ny, nx) - 1 > step:
        step += 1
    return step


def _kept(n: int, step: int) -> np.ndarray:
    """Every ``step``-th node index, always ending on the last node so the mesh spans the map."""
    return np.unique(np.r_[np.arange(0, n - 1, step), n - 1])


def terrain_colors(z: np.ndarray, slope_rad: np.ndarray) -> np.ndarray:
    """RGBA uint8 per node: hypsometric colour by relative height, shaded darker on steep slopes."""
    span = max(float(z.max() - z.min()), 1e-6)
    t = (z - z.min()) / span
    rgb = np.stack([np.interp(t, _RAMP[:, 0], _RAMP[:, c]) for c in (1, 2, 3)], axis=-1)
    rgb *= (1.0 - 0.45 * np.clip(slope_rad / np.radians(50.0), 0.0, 1.0))[..., None]
    alpha = np.full(z.shape + (1,), 255.0)
    return np.concatenate([rgb, alpha], axis=-1).round().astype(np.uint8)


def terrain_mesh(emap: ElevationMap, max_faces: int | None = None):
    """A ``trimesh.Trimesh`` of the terrain with vertex colours, within ``max_faces`` triangles."""
    import trimesh

    step = decimation_step(emap.shape, max_faces)
    ny, nx = emap.shape
    rows, cols = _kept(ny, step), _kept(nx, step)
    z = emap.elevations[np.ix_(rows, cols)]
    xs, ys = cols * emap.resolution_m, rows * emap.resolution_m
    gx, gy = np.meshgrid(xs, ys)
    vertices = np.column_stack([gx.ravel(), gy.ravel(), z.ravel().astype(np.float64)])
    m, n = len(rows), len(cols)
    idx = np.arange(m * n).reshape(m, n)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])  # CCW seen from above
    colors = terrain_colors(z, emap.slope_rad[np.ix_(rows, cols)]).reshape(-1, 4)
    return trimesh.Trimesh(vertices=vertices, faces=faces, vertex_colors=colors, process=False)


def export_mesh(mesh, path: str | os.PathLike) -> Path:
    """Write a mesh as GLB, PLY or OBJ (by suffix) to a temporary name, then rename it into place."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise TerrainError(f"{path}: unknown mesh type {suffix or '(none)'!r}; use one of {', '.join(MESH_SUFFIXES)}")
    data = mesh.export(file_type=suffix[1:])
    return atomic_write_bytes(path, data if isinstance(data, bytes) else data.encode())
